"""The contact stage (Algorithm 1 and the paper's findgrasp): the candidates' generator.

From the object to its cloud (surface samples or a scan, normals), the approach axes, the two
sets of slices per axis, the triplets of each slice (sampled when a level is first asked for)
and the right/left pairs in force closure, best order first.  It is pure geometry: nothing here
touches the simulator.  The query (:func:`toolkit.query.run_query`) walks its steps, hands each
force-closure pair to the robot stages, and tells the search which triplets to skip
(:class:`~toolkit.contacts.search.TripletExclusion`).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np

from ..cloud import MIN_POINTS, Cloud, near_mesh_creases
from ..contacts.search import SearchCounts, TripletExclusion, candidate_grasps
from ..contacts.types import Approach, Grasp, SearchContext
from ..errors import CloudError
from ..objects import LoadedObject, make_cloud, sensor_radius
from ..robot.description import load_fingertips


class LazyTriplets:
    """The triplets of one slice set, sampled the first time a level is asked for."""

    def __init__(self, make, n_levels: int):
        self._make, self._n = make, n_levels
        self._levels: dict[int, object] = {}
        self.elapsed_s = 0.0

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k: int):
        if k not in self._levels:
            t = time.perf_counter()
            self._levels[k] = self._make(k)
            self.elapsed_s += time.perf_counter() - t
        return self._levels[k]

    @property
    def n_triplets(self) -> int:
        return sum(len(t) for t in self._levels.values())

    def sampled(self) -> dict[int, object]:
        """The levels sampled so far: level -> Triplets (read-only; sampling nothing)."""
        return dict(self._levels)


class ContactStage:
    """The contact-level strategies of a pipeline, built for one query.

    ``friction``: the object's, which the metric assumes unless its block sets ``mu``;
    ``robot``: the query has robot stages (the sampler may then offer later, looser passes
    whose candidates get round the robot's failures)."""

    name = "contacts"

    def __init__(self, pipeline, description, friction: float, robot: bool):
        self.pipeline = pipeline
        self.ctx = SearchContext.from_description(description)
        self.approach = pipeline.build("approach")
        self.slicer = pipeline.build("slicer")
        # a sampler that prefers some triplets (cross_slice: the end caps) may offer other passes
        # (cross_slice: a pinch, a looser end-cap test), searched in turn when the passes before
        # found no grasp: none the robot can take with robot stages, none in force closure without
        self.passes = pipeline.build("sampler").passes(robot)
        self.pairing = pipeline.build("pairing")
        self.metric = pipeline.build_metric(friction)

    def cloud(self, obj: LoadedObject, rng: np.random.Generator, timings: dict) -> Cloud:
        """The cloud to search (``timings`` gets ``cloud`` and ``normals`` in ms); the points that
        rest on the support are left out (fingers cannot get under the object), and with
        ``crease_radius_m`` a mesh's samples that near a crease (``crease_dropped`` counts them)."""
        cfg = self.pipeline.cloud
        info: dict = {}
        pts, normals, _ = make_cloud(obj, cfg, rng, timings, info)
        self.whole_cloud = (pts, normals)  # with the points on the support: what a reconstruction encloses
        keep = np.ones(len(pts), dtype=bool)
        if cfg.bottom_clearance_m > 0:
            keep = pts[:, 2] > pts[:, 2].min() + cfg.bottom_clearance_m

        def drop(mask: np.ndarray, kept: str) -> int:
            """Leave out the kept points of ``mask``, how many; too few left is a CloudError
            (``kept``: what the ones left are)."""
            n = int((keep & mask).sum())
            keep[mask] = False
            if keep.sum() < MIN_POINTS:
                raise CloudError(f"{obj.source}: {int(keep.sum())} of {len(pts)} {kept}")
            return n

        self.unreliable_dropped = 0
        if "variation" in info:
            self.unreliable_dropped = drop(
                info["variation"] > cfg.max_surface_variation,
                f"points have a reliable normal (surface variation at most {cfg.max_surface_variation:g} over "
                f"{sensor_radius(obj, cfg) * 1e3:.0f} mm): too few to search (raise cloud.max_surface_variation, or "
                "cloud.sensor_normals_radius_m for noisier clouds)")
        self.crease_dropped = 0
        completed = info.get("completed")
        radius = self.crease_radius_m
        if obj.mesh is not None and cfg.name == "surface" and radius > 0:
            t = time.perf_counter()
            self.crease_dropped = drop(
                near_mesh_creases(obj.mesh, pts, radius, cfg.crease_angle_deg),
                f"samples lie {radius * 1e3:.0f} mm or more from every crease sharper than {cfg.crease_angle_deg:g} "
                "deg: too few to search (cloud.crease_radius_m: 0 searches them all)")
            timings["normals"] = timings.get("normals", 0.0) + (time.perf_counter() - t) * 1e3
        if keep.sum() < MIN_POINTS:
            raise CloudError(f"{obj.source}: {int(keep.sum())} of {len(pts)} points lie above the support and have a "
                             f"reliable normal: too few to search (at least {MIN_POINTS})")
        #: per point of the searched cloud: it came from shape completion (None: nothing completed)
        self.completed = None if completed is None else completed[keep]
        return Cloud(pts[keep], normals[keep])

    @property
    def crease_radius_m(self) -> float:
        r = self.pipeline.cloud.crease_radius_m
        return float(load_fingertips().pad_radius_m if r is None else r)

    def axes(self, cloud: Cloud) -> Approach:
        return self.approach.compute(cloud, self.ctx)

    def slices(self, cloud: Cloud, axis: np.ndarray, origin: np.ndarray) -> dict:
        return self.slicer.compute(cloud, axis, origin, self.ctx)

    def robot_direction(self, origin: np.ndarray, axis: np.ndarray) -> np.ndarray:
        return self.ctx.robot_direction(origin, axis)

    def triplets(self, cloud: Cloud, sets: dict, sampler, r_dir: np.ndarray, rng: np.random.Generator) -> dict[str, LazyTriplets]:
        return {
            s: LazyTriplets(lambda k, s=s: sampler.sample_slice(cloud, sets[s], k, r_dir, self.ctx, rng), len(sets[s].slices))
            for s in ("right", "left")
        }

    def candidates(self, cloud: Cloud, trip: dict[str, LazyTriplets], axis: np.ndarray, counts: SearchCounts,
                   deadline: float, exclusion: TripletExclusion | None) -> Iterator[Grasp]:
        """Right/left pairs in force closure with quality above the threshold, in the pairing's
        order (``counts`` accumulates the search's figures)."""
        s = self.pipeline.search
        order = self.pairing.order(len(trip["right"]), len(trip["left"]))
        return candidate_grasps(
            cloud, trip["right"], trip["left"], order, self.metric, axis, counts, deadline,
            s.max_pairs_per_axis, s.max_hulls_per_axis, best_bound_first=s.order == "best_bound", exclude=exclusion,
        )
