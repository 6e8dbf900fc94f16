"""The robot: its description (pure data) and, later, URDF, world and IK."""

from .description import FINGERS, SIDES, HandGeometry, RobotDescription, default_description, load_description

__all__ = ["FINGERS", "SIDES", "HandGeometry", "RobotDescription", "default_description", "load_description"]
