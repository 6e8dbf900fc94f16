"""The one mutable thing of a query: the PyBullet world with the robot and the object, the
kinematics every stage writes into, and the caches of the object and of the query.

A :class:`Session` is passed to every stage explicitly.  It can serve many queries in turn
(:func:`toolkit.query.run_query` with ``session=``): building the world (the robot URDF, the
object's concave mesh and interior grid) takes time, so queries on the same object reuse
it.  Queries only set configurations and read collisions; an execution restores what it
changes.  ``close()`` it (or use it as a context manager) when done.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError
from ..mesh import SignedDistance, mesh_hash
from ..robot.description import SIDES
from ..robot.ik import IKWorld
from ..robot.kinematics import RobotJoints, load_kinematics
from ..robot.urdf import RobotModel, load_robot_model

RING_TUCKED = np.array([0.0, 1.45, 1.5, 1.2])  # ring finger curled into the palm, out of the way


@dataclass
class QueryState:
    """What one query accumulates in its session: the object, the seed's random streams, the
    IK answers per triplet, the plans made, the holding torques asked for."""

    obj: object  # toolkit.objects.LoadedObject
    seed: int
    record: bool
    ik_seeds: np.random.Generator
    side_cache: dict = field(default_factory=dict)  # (side, cloud indices) -> SideOutcome
    n_plans: int = 0
    clearance: dict = field(default_factory=dict)  # clearance_m -> {side: Clearance}
    held: tuple | None = None  # (q bytes, mu, N m): the last holding torque
    margins: dict = field(default_factory=dict)  # (q bytes, mu, limit, least normal) -> HoldingMargin


class Session:
    """The PyBullet world, the robot's kinematics and the query's caches (module docstring).

    ``visuals``: load the robot's visual meshes (needed only to render; much slower to build);
    ``gui``: the world is PyBullet's GUI window (a display is needed), and executions run at real
    time in it."""

    def __init__(self, *, visuals: bool = False, model: RobotModel | None = None, gui: bool = False):
        self.model = model or load_robot_model()
        self.kin = load_kinematics()
        self.joints = RobotJoints.create(self.model, self.kin)
        self.visuals = visuals or gui
        self.gui = gui
        self._world = None
        self._ik_world: IKWorld | None = None
        self._mesh_key: str | None = None
        self.home_kin = self.joints.to_kin(self.model.home)
        for s in SIDES:
            d = self.kin.ring_dofs[s]
            self.home_kin[d] = np.clip(RING_TUCKED, self.kin.lower[d], self.kin.upper[d])
        self.query: QueryState | None = None
        self.warmed: set[str] = set()  # the IK solvers whose first call has been made (IKStage.warm_up)

    # ------------------------------------------------------------------ lifecycle
    def begin(self, obj, seed: int = 0, record: bool = False) -> "Session":
        """Start a query on ``obj`` (a LoadedObject with a mesh): the world holds it, the robot is
        at home, the query's caches are empty.  ``record``: the execution renders frames (the
        world is rebuilt with visual meshes if it has none)."""
        if obj.mesh is None:
            raise ConfigError(f"{obj.source}: IK needs a mesh for collision checking; point-cloud files support --stages contacts only")
        from ..robot.world import World

        w = self._world
        if w is None or w.closed or (record and not self.visuals):
            if w is not None:
                w.close()
            self.visuals = self.visuals or record
            w = self._world = World(self.model, visuals=self.visuals, gui=self.gui)
            self._ik_world = IKWorld.create(w, self.model, self.kin)
            self._mesh_key = None
        key = mesh_hash(obj.mesh)
        if key != self._mesh_key:  # the object's set-up: its collision model and its distance grid
            w.load_object(obj.mesh)
            SignedDistance.from_mesh(obj.mesh)
            self._mesh_key = key
        w.set_q(self.model.home)
        seeds = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
        self.query = QueryState(obj, int(seed), bool(record), seeds)
        return self

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
        self._world = self._ik_world = None
        self._mesh_key = None
        self.query = None

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def window_open(self) -> bool:
        """With ``gui``: PyBullet's window is still open (the user has not closed it)."""
        import pybullet as p

        w = self._world
        return bool(self.gui and w is not None and not w.closed and p.isConnected(physicsClientId=w.client))

    # ------------------------------------------------------------------ what the stages use
    @property
    def world(self):
        """The :class:`~toolkit.robot.world.World` of the current query."""
        if self._world is None or self.query is None:
            raise ConfigError("this Session has no query: call begin(obj, seed) first")
        return self._world

    @property
    def ik_world(self) -> IKWorld:
        self.world  # raises without a query
        return self._ik_world

    @property
    def obj(self):
        return self.query.obj

    def to_kin(self, q_model: np.ndarray) -> np.ndarray:
        return self.joints.to_kin(q_model)

    def to_model(self, q_kin: np.ndarray) -> np.ndarray:
        return self.joints.to_model(q_kin)

    def ik_rng(self) -> np.random.Generator:
        """A new random stream for one IK call, drawn from the query's seed."""
        return np.random.default_rng(self.query.ik_seeds.integers(2**32))

    def plan_seed(self) -> int:
        """The planner's seed for the query's next plan."""
        seed = self.query.seed * 1000 + self.query.n_plans
        self.query.n_plans += 1
        return seed

    def clearance(self, clearance_m: float) -> dict:
        """{side: :class:`~toolkit.robot.clearance.Clearance`} of the query's object and support
        for the IK's clearance terms (built once per query and clearance)."""
        hit = self.query.clearance.get(clearance_m)
        if hit is None:
            from ..robot.clearance import Clearance

            sdf = SignedDistance.from_mesh(self.obj.mesh)
            w = self.world
            hit = self.query.clearance[clearance_m] = {
                s: Clearance(self.kin, s, sdf, w.support_top_z, self.model.touch_links[s], clearance_m) for s in SIDES
            }
        return hit

    def holding_margin(self, q_model: np.ndarray, mu: float, torque_limit_nm: float, min_normal_n: float):
        """:func:`~toolkit.robot.grip.grasp_holding_margin` of the six fingertips at ``q_model``
        on the query's object (its mass and centre of mass); answers are kept for the query
        (the screen, the result and the execution ask of the same solution)."""
        from ..robot.grip import grasp_holding_margin

        key = (np.asarray(q_model, dtype=float).tobytes(), float(mu), float(torque_limit_nm), float(min_normal_n))
        hit = self.query.margins.get(key)
        if hit is None:
            hit = self.query.margins[key] = grasp_holding_margin(
                self.joints, q_model, self.world.object_mesh, self.obj.mass_kg, mu, torque_limit_nm, min_normal_n)
        return hit

    def holding_torque(self, q_model: np.ndarray, mu: float) -> float:
        """:func:`~toolkit.robot.grip.holding_torque` at ``q_model`` for the query's object (its
        weight, friction ``mu``, no least normal force); the last answer is kept (the screen and
        the execution of one solution ask twice)."""
        from ..robot.grip import holding_torque

        key = (np.asarray(q_model, dtype=float).tobytes(), float(mu))
        held = self.query.held
        if held is not None and held[:2] == key:
            return held[2]
        tau = holding_torque(self.joints, q_model, self.world.object_mesh, self.obj.mass_kg, mu, 0.0)
        self.query.held = (*key, tau)
        return tau
