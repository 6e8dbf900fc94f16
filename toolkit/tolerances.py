"""Every tolerance and threshold that decides a verdict, in one place, with its unit in its name.

A verdict here is an answer the toolkit reports: an IK solution accepted, a configuration
collision-free, a path clean, an object at rest, a lift achieved.  Solver step sizes and
budgets are not verdicts: they stay with their algorithms, and strategy parameters are in
their pydantic configs.
"""

from __future__ import annotations

# ------------------------------------------------------------------ inverse kinematics
#: no IK answer is accepted with a fingertip farther than this from its contact, by PyBullet's
#: forward kinematics (independent of the solver's Pinocchio model)
FK_CHECK_TOL_M = 0.005
#: a solver's answer may leave a clearance sphere this far inside its clearance
IK_CLEARANCE_TOL_M = 0.0015
#: the distal phalanges' clearance spheres may sink this far into the object while solving
DISTAL_SINK_M = 0.003
#: another IK solution of the same contacts differs from those before it by more than this in
#: some joint; Levenberg-Marquardt from nearby starts converges to one configuration within 1e-3
ALT_DISTINCT_RAD = 0.05

# ------------------------------------------------------------------ collision queries
#: links not allowed to touch the object stay this far from it at an IK answer
OBJECT_MARGIN_M = 0.003
#: links allowed to touch the object (the used fingers' distal phalanges) may penetrate this deep
ALLOWED_DEPTH_M = 0.005
#: distances within this of a threshold count as touching, not colliding
TOUCH_TOL_M = 1e-6
#: bounding spheres are inflated by this before the exact query
SPHERE_SLACK_M = 1e-3
#: a bounding sphere certifies a link clear of the support or the object with this much to spare
CERTIFY_EPS_M = 1e-3
#: the collision margin PyBullet's URDF import gives a convex hull (Bullet's
#: gUrdfDefaultCollisionMargin): its hulls reach this far beyond their vertices' convex hull,
#: so an exact distance between those hulls overstates PyBullet's by up to this per hull
PYBULLET_HULL_MARGIN_M = 1e-3
#: what a signed-distance grid's lower bound subtracts, in grid pitches: a cell's half diagonal
#: (0.87) the mesh may fill anywhere, plus slack for a surface cell the samples missed
SDF_ERROR_PITCHES = 1.5

# ------------------------------------------------------------------ motion
#: clearance between the robot's own links during transit (touching is a collision)
TRANSIT_MARGIN_M = 0.0
#: clearance of every link from the support during transit: the arms follow the path with a
#: tracking error of about 0.01 rad at 1 rad/s in physics
TRANSIT_SUPPORT_MARGIN_M = 0.01
#: clearance of the links that may not touch the object during the final approach
APPROACH_MARGIN_M = 0.0
#: no link moves more than this between two checks of a path
RECHECK_STEP_M = 0.01
#: the pre-grasp and lift poses are solved until each palm's pose error is below this
#: (metres of position and radians of rotation alike)
PALM_POSE_TOL = 1e-9

# ------------------------------------------------------------------ execution verdict
#: the lift's arm targets must put the palms this close to their raised poses
LIFT_TOL_M = 0.005
#: while settling on its support the object must stay within these of where it was placed
SETTLE_MOVE_TOL_M = 0.005
SETTLE_TURN_TOL_DEG = 3.0

# ------------------------------------------------------------------ force closure
#: rank 6 of the cone wrenches: smallest singular value above this times max(1, the largest)
GATE_RANK_REL = 1e-6
#: the origin is a strictly positive combination when NNLS leaves at most this residual,
#: relative to max(1, |W^T 1|)
GATE_RESIDUAL_REL = 1e-9

# ------------------------------------------------------------------ clouds
#: a cloud whose smallest principal standard deviation is below this is flat
FLAT_STD_M = 1e-4

# ------------------------------------------------------------------ checks against a true mesh
#: a contact reported on a cloud lies within this of the true surface (toolkit.verify)
TRUE_CONTACT_TOL_M = 0.005
#: its normal within this of the true face's (the friction cone at mu 0.4 is 22 deg)
TRUE_NORMAL_TOL_DEG = 20.0
