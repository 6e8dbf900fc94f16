"""Execution controllers (family ``controller``): how the robot follows the plan, grips, lifts and
holds in physics.

All follow the path under joint position control, squeeze, raise both palms ``lift_m``, hold
``hold_s`` and run the disturbance test (:func:`~toolkit.robot.physics.execute_grasp`); they
differ in how the fingers squeeze:

* ``squeeze_offset`` (the default) — the grip of common dexterous-grasp benchmarks: every
  finger joint targets the grasp pose with the pad ``squeeze_offset_m`` into the surface along
  the inward normal and ``raise_offset_m`` up (:func:`~toolkit.robot.grip.plan_squeeze_offset`),
  under position control with ``finger_torque_nm``: blocked by the object, the joints press;
* ``balanced_grip`` — forces that carry the object's weight inside friction cones of
  ``mu / safety`` with the least finger-joint torque (a linear program), the largest safety up
  to ``grip_safety`` that ``finger_torque_nm`` allows, each realised by one force-limited pushing
  joint per finger (:func:`~toolkit.robot.grip.plan_grip`);
* ``equal_grip`` — every fingertip pushes ``min_grip_force_n`` along the inward surface normal,
  one pushing joint per finger.

``mu`` is the friction the query assumes (``metric.mu``, by default the object's); physics uses
the object's own.  Building a controller imports no simulator: the physics module is imported
when a grasp is executed.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from .families import CONTROLLER
from ..registry import Strategy, StrategyConfig
from .grip import ALLEGRO_TORQUE_NM, GripParams, plan_grip, plan_squeeze_offset

UR5_TORQUE_NM = [150.0, 150.0, 150.0, 28.0, 28.0, 28.0]  # shoulder pan/lift, elbow (size 3), wrists (size 1)


class ControllerConfig(StrategyConfig):
    """Parameters every controller has (immutable, unknown keys rejected)."""

    # simulation
    timestep_s: float = Field(1.0 / 120.0, gt=0, le=0.01, description="physics time step")
    solver_iterations: int = Field(
        200, ge=5, le=1000, description="Bullet constraint solver iterations per step (fewer: the fingertip contacts creep)"
    )
    settle_s: float = Field(0.3, ge=0, description="the object settles on the support before the robot moves")
    # approach
    arm_speed_rad_s: float = Field(1.0, gt=0, le=3.15, description="largest arm joint speed along the path (UR5 max pi)")
    finger_speed_rad_s: float = Field(1.5, gt=0, description="largest finger joint speed along the path")
    ramp_s: float = Field(0.3, ge=0, description="speed ramps up and down over this time at both ends of a motion")
    arm_position_gain: float = Field(0.2, gt=0, le=1, description="PyBullet positionGain of the arm motors")
    finger_position_gain: float = Field(0.2, gt=0, le=1, description="PyBullet positionGain of the finger motors")
    arm_torque_nm: list[float] = Field(
        UR5_TORQUE_NM, min_length=6, max_length=6,
        description="per UR5 joint (shoulder pan, shoulder lift, elbow, wrist 1-3)",
    )
    # grip
    min_grip_force_n: float = Field(3.0, gt=0, description="normal force of every fingertip at least this")
    finger_torque_nm: float = Field(
        ALLEGRO_TORQUE_NM, gt=0, description="most torque of a finger joint (Allegro: 0.7); the grip is scaled to it"
    )
    finger_approach_torque_nm: float = Field(
        0.3, gt=0, description="finger motors' limit along the path: compliant where a contact is a few mm off"
    )
    finger_joint_damping: float = Field(
        0.0, ge=0, description="viscous damping of the finger joints (N m s/rad); Bullet applies it explicitly, so "
        "the URDF's 10 (vendor value) makes the light finger links explode: it is replaced by this",
    )
    finger_link_inertia_kgm2: float = Field(
        1e-4, ge=0, description="finger links get at least this rotational inertia (kg m^2): the reflected inertia of "
        "the geared joint motors; with the bare 1e-6 of the links the solver does not converge",
    )
    push_margin: float = Field(1.5, ge=1, description="the pushing joint's torque limit is the planned torque times this")
    squeeze_rad: float = Field(0.3, gt=0, le=1.5, description="finger targets this far past the contact")
    push_max_angle_deg: float = Field(
        60.0, gt=0, le=90, description="a finger whose best pushing joint moves its pad further than this from the "
        "inward normal pushes with no joint: it holds every angle with finger_torque_nm (90: every finger pushes)",
    )
    close_s: float = Field(0.4, gt=0, description="finger targets ramp past the contacts over this time")
    grip_settle_s: float = Field(0.3, ge=0, description="wait after closing, before the lift")
    # lift and hold
    lift_m: float = Field(0.10, gt=0, le=0.5, description="both palms rise this much")
    lift_speed_m_s: float = Field(0.10, gt=0, le=1.0, description="palm speed of the lift")
    hold_s: float = Field(2.0, ge=0, description="hold the object this long after the lift")
    # contact model (the object's own friction is the object's: --friction, objects: [{friction}])
    spinning_friction_m: float = Field(0.0, ge=0, description="torsional friction at the object's contacts (Bullet)")
    friction_anchor: bool = Field(
        True, description="Bullet's friction anchors on the object's contacts from the lift on: sticking contacts "
        "do not creep under load",
    )
    support_rolling_friction_m: float = Field(
        0.05, ge=0, description="rolling and torsional resistance (m) of the object on the support"
    )
    # verdict
    drop_tolerance_m: float = Field(
        0.02, gt=0, description="the object moving more than this relative to the hands while held => not lifted"
    )
    stop_on_drop: bool = Field(True, description="stop as soon as the object moved 2x the tolerance relative to the hands")
    # disturbance test, after the hold
    disturbance_fraction: float = Field(
        0.5, ge=0, description="a held object is pushed along +-x, +-y, +-z in turn with this times its weight (0: no test)"
    )
    disturbance_s: float = Field(0.5, gt=0, le=10, description="each push lasts this long")
    # recording (record=True)
    fps: float = Field(10.0, gt=0, le=60, description="frames per simulated second")
    frame_width: int = Field(640, ge=16, le=1920)
    frame_height: int = Field(480, ge=16, le=1080)
    camera_offset_m: list[float] = Field(
        [0.0, 0.9, 0.25], min_length=3, max_length=3,
        description="camera position relative to the object's rest position (world axes), looking at it",
    )
    camera_fov_deg: float = Field(55.0, gt=5, lt=170)


class _SqueezeController(Strategy):
    """Joint position control along the path, one pushing joint per finger, palms lifted."""

    def grip_params(self, mu: float) -> GripParams:
        raise NotImplementedError

    def finger_torque_limit_nm(self) -> float:
        return float(self.config.finger_torque_nm)

    def grip_fn(self, kinematics, mu: float):
        """``grip(q_grasp, mesh, com, mass_kg, base_force) -> GripPlan`` of this controller."""
        params = self.grip_params(mu)

        def grip(q_grasp, mesh, com, m, base_force):
            return plan_grip(kinematics, params, q_grasp, mesh, com, m, base_force)

        return grip

    def execute(self, world, path: np.ndarray, *, mass_kg: float, friction: float, assumed_mu: float, kinematics,
                record: bool = False):
        from .physics import execute_grasp

        grip = self.grip_fn(kinematics, assumed_mu)
        return execute_grasp(world, path, joints=kinematics, config=self.config, grip=grip, mass_kg=mass_kg,
                             friction=friction, record=record)

    def _params(self, mu: float, balanced: bool, **extra) -> GripParams:
        c = self.config
        return GripParams(balanced, float(mu), c.min_grip_force_n, c.finger_torque_nm, c.push_margin, c.squeeze_rad,
                          c.push_max_angle_deg, **extra)


@CONTROLLER.register("balanced_grip")
class BalancedGrip(_SqueezeController):
    """Fingertip forces that carry the weight inside friction cones of mu / safety with the least
    joint torque (linear program), each realised by one force-limited pushing joint."""

    class Config(ControllerConfig):
        name: Literal["balanced_grip"] = "balanced_grip"
        grip_safety: float = Field(2.0, ge=1, description="the forces would hold with friction mu / this")
        grip_lp: Literal["joints", "realised"] = Field(
            "realised", description="the forces minimise the largest joint torque |J^T f| (joints) or also the pushing "
            "joint's torque limit the one-joint realisation needs, margin included (realised)",
        )

    def grip_params(self, mu: float) -> GripParams:
        return self._params(mu, True, safety_max=self.config.grip_safety, lp=self.config.grip_lp)


@CONTROLLER.register("equal_grip")
class EqualGrip(_SqueezeController):
    """Every fingertip pushes min_grip_force_n along the inward surface normal, each through one
    force-limited pushing joint."""

    class Config(ControllerConfig):
        name: Literal["equal_grip"] = "equal_grip"

    def grip_params(self, mu: float) -> GripParams:
        return self._params(mu, False)


@CONTROLLER.register("squeeze_offset")
class SqueezeOffset(_SqueezeController):
    """The squeeze-offset position grip of common dexterous-grasp benchmarks: every finger joint
    targets the grasp pose with the pad moved squeeze_offset_m into the surface (along the
    inward normal), all under position control with finger_torque_nm."""

    class Config(ControllerConfig):
        name: Literal["squeeze_offset"] = "squeeze_offset"
        squeeze_offset_m: float = Field(0.01, gt=0, le=0.05, description="the pads' targets this far inside the surface")
        raise_offset_m: float = Field(
            0.005, ge=0, le=0.05, description="and this far up: the fingers take up the weight by friction before the lift"
        )

    def grip_fn(self, kinematics, mu: float):
        c = self.config

        def grip(q_grasp, mesh, com, m, base_force):
            return plan_squeeze_offset(kinematics, q_grasp, mesh, c.squeeze_offset_m, c.finger_torque_nm, base_force,
                                       raise_m=c.raise_offset_m)

        return grip
