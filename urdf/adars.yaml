# ADARS (Anthropomorphic Dual Arm Robotic System, IOC-UPC): two UR5 arms, an Allegro hand on each.
# The one description of the robot that the geometry stages read (v, robot direction, hand sizes).
# World frame = the robot model at the identity pose.
name: ADARS
arms:
  # Arm base poses from the authors' own dual-arm layout (Kautham demo, numbers only; see shared/FACTS.md):
  # position (m), rotation as axis-angle (unit axis, radians).
  left:
    base_position: [-0.2396, 0.0, 0.6099]
    base_axis: [0.377964, -0.912487, -0.156558]
    base_angle: 2.41885
  right:
    base_position: [0.2396, 0.0, 0.6099]
    base_axis: [0.377964, -0.912487, 0.156558]
    base_angle: -2.41885
hand:
  # Allegro hand, thumb + index + middle used (precision grasp, fingertip contacts).
  # Figures from forward kinematics of the vendor URDF (example-robot-data allegro_right_hand.urdf),
  # 3000 uniform joint samples within limits, fingertip = origin of link_{3,7,15}.0_tip
  # (tests/test_robot_description.py recomputes them):
  #   thumb-index  distance p5 0.034, p95 0.180, max 0.254 m
  #   thumb-middle distance p5 0.041, p95 0.204, max 0.280 m
  #   index-middle distance p5 0.034, p95 0.152, max 0.204 m
  #   fingertip triangle area p95 0.0075 m^2, max 0.0143 m^2
  #   middle fingertip reach from the palm 0.136 m
  # Limits below are the p95 figures (the extremes need contorted fingers), index-middle capped
  # at 0.10 m so the two fingers can stay side by side.
  d_min_m: 0.02            # two fingertip pads (radius ~0.012 m) cannot come closer
  d_min_index_middle_m: 0.035  # side by side, index and middle (bases 0.0435 m apart) touch below this
  d_max_m:
    thumb_index: 0.18
    thumb_middle: 0.20
    index_middle: 0.10
  area_max_m2: 0.0075      # A_hand of eq. (2)
  finger_length_m: 0.136   # sets MaxSlice: slices reach this deep from each extreme
workspace:
  # Default object placement: the object's bounding-box centre goes here (world frame, m),
  # in front of and below the shoulders, between the two arms. The robot faces +y (its right arm
  # is at +x), so the object is on the +y side.
  object_position: [0.0, 0.55, 0.30]
fingertips:
  # Allegro tips (link_{3,7,11,15}.0_tip): the tip mesh is a cylinder of radius 12 mm capped by a hemisphere
  # whose centre is the tip link origin (least-squares sphere fit to link_3.0_tip.STL and
  # link_15.0_tip.STL, residual < 0.1 mm; urdf/build_adars.py redoes the fit).  The contact frame
  # <side>_<finger>_contact sits on the pad on the palm side: the direction the tip moves when the
  # distal joint flexes (axis y x offset z = +x of the tip link), at the pad radius.
  pad_radius_m: 0.012
  contact_offset_m: [0.012, 0.0, 0.0]   # tip link frame (index, middle)
  contact_normal: [1.0, 0.0, 0.0]       # tip link frame; the contact frame's +z
  # The thumb opposes the fingers with its end (measured in urdf/build_adars.py: mean direction
  # to the fingers 23 deg from the tip axis), so its contact is the end of the dome.
  thumb_contact_offset_m: [0.0, 0.0, 0.012]
  thumb_contact_normal: [0.0, 0.0, 1.0]
support:
  # Table top under the object (PyBullet world): its top face is gap_m below the object's lowest
  # point; top_z_m when no object is loaded (an object of 0.30 m height centred at workspace
  # object_position rests on it).
  size_m: [0.50, 0.40, 0.04]
  xy_m: [0.0, 0.55]
  gap_m: 0.002
  top_z_m: 0.15
home:
  # Joint angles (rad) of the start/rest configuration: hands raised and out to the sides
  # (palms at about (+-0.62, 0.22, 0.95) m, fingers up, palms facing the midline), elbows out,
  # clear of the object region and of each other (>= 5 cm from a 0.5 m box at workspace
  # object_position and from each other; tests/test_robot_model.py checks it in PyBullet).
  # Found by IK of the palm pose; the left arm is the mirror image of the right
  # (q_left = (-q1, -pi - q2, -q3, pi - q4, -q5, -q6)).  Fingers open, slightly flexed; ring
  # fingers curled out of the way.  Arm order: shoulder_pan, shoulder_lift, elbow, wrist_1..3;
  # finger order: Allegro joints base to tip (index 0-3, middle 4-7, ring 8-11, thumb 12-15).
  right:
    arm: [-0.1529, -1.9795, -2.3359, 0.409, 1.4351, -0.1089]
    index: [0.0, 0.3, 0.3, 0.3]
    middle: [0.0, 0.3, 0.3, 0.3]
    ring: [0.0, 1.2, 1.2, 1.2]
    thumb: [0.9, 0.3, 0.3, 0.3]
  left:
    arm: [0.1529, -1.1621, 2.3359, 2.7326, -1.4351, 0.1089]
    index: [0.0, 0.3, 0.3, 0.3]
    middle: [0.0, 0.3, 0.3, 0.3]
    ring: [0.0, 1.2, 1.2, 1.2]
    thumb: [0.9, 0.3, 0.3, 0.3]
