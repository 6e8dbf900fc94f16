"""Why a stage refused a candidate: one enum for every stage, so a result says what went wrong
as a value and not only as a sentence.

Each stage's outcome (:mod:`toolkit.stages.outcome`) carries one of these with a reason that
says it with numbers ("forward-kinematics check 7.2 mm").  The values are stable short codes.
"""

from __future__ import annotations

from enum import Enum


class Failure(str, Enum):
    # inverse kinematics (one hand, then both)
    IK_NO_SOLUTION = "ik_no_solution"  # the solver found nothing within its budget
    IK_FK_CHECK = "ik_fk_check"  # PyBullet's forward kinematics puts a fingertip off its contact
    IK_COLLISION = "ik_collision"  # the hand's solution collides (object, support, itself)
    IK_ARMS_COLLIDE = "ik_arms_collide"  # each hand's solution is clear, the two together are not
    # the holding screen before planning
    CANNOT_CARRY = "cannot_carry"  # the fingertips cannot carry the weight within the finger torque
    # planning
    NO_PREGRASP = "no_pregrasp"  # no collision-free pre-grasp pose
    APPROACH_COLLIDES = "approach_collides"  # the straight final approach collides
    FINGERS_CANNOT_OPEN = "fingers_cannot_open"  # the fingers cannot take the pre-grasp opening at home
    NO_TRANSIT = "no_transit"  # the planner found no path from home to the pre-grasp
    # execution in physics
    NOT_AT_REST = "not_at_rest"  # the object moved while settling, before the robot did
    PALMS_CANNOT_LIFT = "palms_cannot_lift"  # the arms cannot raise the palms as far as asked
    SLIPPED = "slipped"  # the object moved relative to the hands beyond the tolerance
    NOT_RAISED = "not_raised"  # the object did not rise as far as the palms
    ON_SUPPORT = "on_support"  # the object still touches its support
