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
