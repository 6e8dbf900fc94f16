"""Pictures of a grasp query: the contacts (:func:`plot_contacts`, like Fig. 6 of the paper: the
object's point cloud, the two sets of slices of Fig. 3 and the six contacts with their outward
normals), the robot at the grasp (:func:`render_grasp`, like Fig. 7, PyBullet's CPU renderer)
and the execution's frames (:func:`write_gif`, :func:`write_frames`).

The contacts picture has two panels: a 3D perspective view (world frame) and the view from the robot side, an
orthographic camera looking along -r (r = ``trace.robot_direction``, from the object towards
the robot) with the world vertical up on screen.  r is orthogonal to the approach axis a, so a
horizontal a lies along the screen's horizontal (the image plane is the plane of a and the
vertical); a tilted a shows tilted.  In that view, contacts on the far side of the object
(away from the robot, usually the thumbs) are drawn hollow on top of the near ones.

Matplotlib is driven through ``Figure`` + ``FigureCanvasAgg`` only: no pyplot state, no
display, no change of the global backend.  Everything is drawn in metres.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .result import GraspResult

from .errors import InputError
from .robot.description import FINGERS, SIDES  # grasp rows: right (thumb, index, middle), then left

# Colours: the right hand in warm colours, the left hand in cool colours.
CLOUD_COLOUR = "#c4c4c4"
SLICE_CMAP = {"right": "YlOrRd", "left": "PuBu"}
SLICE_RANGE = {"right": (0.92, 0.30), "left": (0.97, 0.45)}  # colormap value of level 0 (the extreme) -> deepest
HAND_COLOUR = {"right": "#ff1f1f", "left": "#1f6bff"}
NORMAL_COLOUR = {"right": "#7a0000", "left": "#001a66"}
FINGER_MARKER = {"thumb": "*", "index": "^", "middle": "s"}
FINGER_SIZE = {"thumb": 420.0, "index": 190.0, "middle": 160.0}  # points^2; the star needs more area
DPI = 110
FIGSIZE = (16.5, 8.0)  # inches, for a robot-side view as wide as high
PANEL_W = 6.0  # inches per unit of panel width ratio (about)


def plot_contacts(result: "GraspResult", path: str | Path, title: str | None = None, max_points: int = 6000) -> Path:
    """Write a PNG of ``result`` (3D perspective view + orthographic view from the robot side).

    The grey cloud is subsampled to ``max_points`` (deterministically); the slice points are
    capped at ``max_points`` as well.  Parent directories of ``path`` are created.  Returns the path.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if max_points < 1:
        raise ValueError(f"max_points must be >= 1, got {max_points}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sc = _Scene(result, int(max_points))
    rv = _RobotView(sc) if sc.ok else None
    # a wide robot-side view gets a wider panel (the figure grows; the other panels keep their size)
    w2 = 1.0 if rv is None else float(np.clip(0.95 / max(rv.aspect, 1e-3), 1.0, 1.6))
    fig = Figure(figsize=(FIGSIZE[0] + (w2 - 1.0) * PANEL_W, FIGSIZE[1]), dpi=DPI)
    FigureCanvasAgg(fig)
    try:
        _draw(fig, sc, rv, w2, title)
        fig.savefig(path, format="png", dpi=DPI)
    finally:
        fig.clear()
    return path


# ----------------------------------------------------------------------------- geometry


class _Scene:
    """What is drawn, in world coordinates (both panels share it)."""

    def __init__(self, result: "GraspResult", max_points: int):
        self.result = result
        self.grasp = result.grasp
        tr = result.trace
        self.trace = tr
        rng = np.random.default_rng(0)
        if tr is None:
            self.ok = False
            return
        self.ok = True
        pts = np.asarray(tr.cloud.points, dtype=float)
        self.pts = pts
        self.n = len(pts)
        a = _unit(tr.axis)
        if self.grasp is not None and self.grasp.axis is not None:
            a = _unit(self.grasp.axis)
        self.a = a
        self.O = np.asarray(tr.origin, dtype=float)
        self.r = _unit(tr.robot_direction)

        # slices: per side a list of (level, indices), subsampled together to <= max_points
        self.slices: dict[str, list[tuple[int, np.ndarray]]] = {}
        self.n_levels: dict[str, int] = {}
        total = sum(len(s.indices) for side in SIDES for s in _slices_of(tr, side))
        frac = min(1.0, max_points / total) if total else 1.0
        in_slice = np.zeros(self.n, dtype=bool)
        for side in SIDES:
            out = []
            ss = _slices_of(tr, side)
            self.n_levels[side] = max((s.level for s in ss), default=-1) + 1
            for s in ss:
                idx = np.asarray(s.indices, dtype=np.int64)
                in_slice[idx] = True
                if frac < 1.0 and len(idx):
                    k = max(1, int(round(frac * len(idx))))
                    idx = np.sort(rng.choice(idx, size=k, replace=False))
                out.append((int(s.level), idx))
            self.slices[side] = out

        rest = np.flatnonzero(~in_slice)
        if len(rest) > max_points:
            rest = np.sort(rng.choice(rest, size=max_points, replace=False))
        self.grey = rest
        self.n_shown = len(rest) + sum(len(i) for side in SIDES for _, i in self.slices[side])

        lo, hi = pts.min(axis=0), pts.max(axis=0)
        self.size = float(np.max(hi - lo)) if self.n else 0.1
        self.arrow = float(np.clip(0.15 * self.size, 0.03, 0.08))
        t = (pts - self.O) @ a
        pad = 0.18 * self.size
        self.axis_ends = np.stack([self.O + (t.min() - pad) * a, self.O + (t.max() + pad) * a])

        # view from the robot side: an orthographic camera looking along -r (from the robot
        # towards the object).  Screen up w = the world vertical as that camera sees it; screen
        # right h = d x w.  The axis a is orthogonal to r, so for a horizontal a the image plane
        # is exactly the plane spanned by a and the vertical, with a along h.
        d = -self.r
        up = np.array([0.0, 0.0, 1.0])
        w = up - (up @ self.r) * self.r
        if np.linalg.norm(w) < 1e-6:  # robot straight above: keep a horizontal on screen
            w = np.cross(a, self.r)
        w = _unit(w)
        self.w = w
        self.h = _unit(np.cross(d, w))

    def project(self, p: np.ndarray) -> np.ndarray:
        """(m,3) world -> (m,3): screen right, screen up, towards the robot (depth); offsets from O."""
        q = np.asarray(p, dtype=float) - self.O
        return q @ self.basis.T

    @property
    def basis(self) -> np.ndarray:
        return np.stack([self.h, self.w, self.r])

    def slice_colour(self, side: str, level: int):
        from matplotlib import colormaps

        n = max(self.n_levels[side], 1)
        lo, hi = SLICE_RANGE[side]
        v = lo if n == 1 else lo + (hi - lo) * level / (n - 1)
        return colormaps[SLICE_CMAP[side]](v)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World bounding box of everything drawn."""
        parts = [self.pts, self.axis_ends]
        if self.grasp is not None:
            g = np.asarray(self.grasp.points, float)
            parts += [g, g + self.arrow * np.asarray(self.grasp.normals, float)]
        allp = np.vstack(parts)
        return allp.min(axis=0), allp.max(axis=0)


def _slices_of(tr, side: str):
    s = (tr.slices or {}).get(side)
    return tuple(s.slices) if s is not None else ()


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(3)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


# ----------------------------------------------------------------------------- drawing


def _draw(fig, sc: "_Scene", rv: "_RobotView | None", w2: float, title: str | None) -> None:
    from matplotlib.gridspec import GridSpec

    result = sc.result
    W = fig.get_figwidth()
    gs = GridSpec(1, 3, figure=fig, width_ratios=[1.05, w2, 0.34], left=0.1 / W, right=1.0 - 0.25 / W, bottom=0.16, top=0.90,
                  wspace=0.2)
    ax3 = fig.add_subplot(gs[0, 0], projection="3d", proj_type="persp", computed_zorder=False)
    ax2 = fig.add_subplot(gs[0, 1])
    side = gs[0, 2].subgridspec(4, 1, height_ratios=[0.5, 0.5, 0.25, 6.0], hspace=1.6)

    fig.suptitle(_title(result, title), fontsize=14, fontweight="bold")
    if sc.ok:
        _draw_3d(ax3, sc)
        _draw_robot_view(ax2, sc, rv)
    else:
        msg = f"no search trace (failed_stage: {result.failed_stage})\nnothing to draw"
        ax3.set_axis_off()
        ax3.text2D(0.5, 0.5, msg, ha="center", va="center", transform=ax3.transAxes, fontsize=11)
        ax2.set_axis_off()
        ax2.text(0.5, 0.5, msg, ha="center", va="center", transform=ax2.transAxes, fontsize=11)
    _draw_side(fig, side, sc)


def _title(result, title: str | None) -> str:
    base = title if title is not None else f"{result.object_name}: bimanual grasp contacts"
    if result.grasp is None:
        base += f"  —  no grasp found (failed_stage: {result.failed_stage})"
    return base


def _draw_3d(ax, sc: _Scene) -> None:
    P = sc.pts
    g = sc.grasp
    ax.scatter(*P[sc.grey].T, s=2.0, c=CLOUD_COLOUR, alpha=0.55, linewidths=0, depthshade=False, zorder=1)
    for side in SIDES:
        for level, idx in sc.slices[side]:
            if len(idx):
                ax.scatter(*P[idx].T, s=5.0, color=sc.slice_colour(side, level), linewidths=0, depthshade=False, zorder=2)
    e = sc.axis_ends
    ax.plot(*e.T, color="black", lw=1.6, ls=(0, (8, 3, 2, 3)), zorder=3)
    ax.scatter(*sc.O, s=70, marker="P", c="black", edgecolors="white", linewidths=0.8, depthshade=False, zorder=4)
    ax.text(*(sc.O + np.array([0.0, 0.0, 0.03 * sc.size])), " O", fontsize=11, fontweight="bold", zorder=9)
    if g is not None:
        pts, nrm = np.asarray(g.points, float), np.asarray(g.normals, float)
        for h, side in enumerate(SIDES):
            rows = slice(3 * h, 3 * h + 3)
            ax.quiver(
                *pts[rows].T, *nrm[rows].T, length=sc.arrow, normalize=True, arrow_length_ratio=0.3,
                color=NORMAL_COLOUR[side], linewidths=2.0, zorder=5,
            )
        for k, (side, finger) in enumerate((s, f) for s in SIDES for f in FINGERS):
            ax.scatter(
                *pts[k], s=FINGER_SIZE[finger] * 0.8, marker=FINGER_MARKER[finger], c=HAND_COLOUR[side],
                edgecolors="black", linewidths=1.3, depthshade=False, zorder=6,
            )

    lo, hi = sc.bounds()
    c, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) * 1.02
    ax.set_xlim(c[0] - half, c[0] + half)
    ax.set_ylim(c[1] - half, c[1] + half)
    ax.set_zlim(c[2] - half, c[2] + half)
    ax.set_box_aspect((1, 1, 1), zoom=0.98)
    # camera: from the robot side, raised and turned so that both ends and the depth show
    eye = _unit(sc.r + 0.45 * _unit(np.cross([0.0, 0.0, 1.0], sc.r) if abs(sc.r[2]) < 0.99 else sc.a) + np.array([0, 0, 0.45]))
    ax.view_init(elev=float(np.degrees(np.arcsin(np.clip(eye[2], -1, 1)))), azim=float(np.degrees(np.arctan2(eye[1], eye[0]))))
    from matplotlib.ticker import MaxNLocator
    from mpl_toolkits.mplot3d import proj3d

    # hand labels at the axis ends, running away from the object on screen
    M = ax.get_proj()
    ox = proj3d.proj_transform(*sc.O, M)[0]
    for end, text, colour in ((e[1], "+a: right hand", NORMAL_COLOUR["right"]), (e[0], "left hand", NORMAL_COLOUR["left"])):
        ex = proj3d.proj_transform(*end, M)[0]
        ax.text(*end, ("  " + text) if ex >= ox else (text + "  "), ha="left" if ex >= ox else "right", va="center",
                fontsize=10, fontweight="bold", color=colour, zorder=9)

    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    ax.tick_params(labelsize=8, pad=1)
    ax.set_xlabel("x (m)", labelpad=6)
    ax.set_ylabel("y (m)", labelpad=6)
    ax.set_zlabel("z (m)", labelpad=6)
    ax.set_title("3D perspective view (world frame)", fontsize=12, pad=2)


class _RobotView:
    """Projected geometry and limits of the robot-side panel (known before the layout)."""

    def __init__(self, sc: _Scene):
        g = sc.grasp
        self.P = sc.project(sc.pts)
        self.e = sc.project(sc.axis_ends)
        self.Q = self.N = None
        parts = [self.P[:, :2], self.e[:, :2]]
        if g is not None:
            self.Q = sc.project(np.asarray(g.points, float))
            self.N = np.asarray(g.normals, float) @ sc.basis.T
            parts += [self.Q[:, :2], self.Q[:, :2] + sc.arrow * self.N[:, :2]]
        allp = np.vstack(parts)
        (x0, y0), (x1, y1) = allp.min(axis=0), allp.max(axis=0)
        span = max(x1 - x0, y1 - y0, 1e-6)
        # the hand labels sit just beyond the axis ends, running away from the object
        da = _unit2(self.e[1, :2] - self.e[0, :2])  # screen direction of +a
        self.labels = []
        for side, end, sgn in (("right", self.e[1, :2], 1.0), ("left", self.e[0, :2], -1.0)):
            dv = sgn * da
            pos = end + 0.015 * span * dv
            ha = "left" if dv[0] > 0.35 else "right" if dv[0] < -0.35 else "center"
            va = "bottom" if dv[1] > 0.35 else "top" if dv[1] < -0.35 else "center"
            self.labels.append((side, pos, ha, va))
            # room for the two-line label: about 0.12 x 0.08 of the span
            ext = pos + np.array([0.12 * span * (dv[0] > 0.35) - 0.12 * span * (dv[0] < -0.35), 0.09 * span * np.sign(dv[1])])
            x0, x1 = min(x0, ext[0]), max(x1, ext[0])
            y0, y1 = min(y0, ext[1] - 0.04 * span), max(y1, ext[1] + 0.04 * span)
        m = 0.03 * span
        self.xlim, self.ylim = (x0 - m, x1 + m), (y0 - m, y1 + m)

    @property
    def aspect(self) -> float:
        """Height / width of the panel's data box."""
        return (self.ylim[1] - self.ylim[0]) / (self.xlim[1] - self.xlim[0])


def _draw_robot_view(ax, sc: _Scene, rv: _RobotView) -> None:
    P, e, Q, N = rv.P, rv.e, rv.Q, rv.N
    grey = sc.grey[np.argsort(P[sc.grey, 2])]  # far first: near points over far ones
    ax.scatter(P[grey, 0], P[grey, 1], s=2.0, c=CLOUD_COLOUR, alpha=0.6, linewidths=0, zorder=1)
    for side in SIDES:
        for level, idx in sc.slices[side]:
            if len(idx):
                ax.scatter(P[idx, 0], P[idx, 1], s=5.0, color=sc.slice_colour(side, level), linewidths=0, zorder=2)
    ax.plot(e[:, 0], e[:, 1], color="black", lw=1.6, ls=(0, (8, 3, 2, 3)), zorder=3)
    ax.scatter([0], [0], s=80, marker="P", c="black", edgecolors="white", linewidths=0.8, zorder=4)
    ax.annotate("O", (0, 0), xytext=(6, 6), textcoords="offset points", fontsize=11, fontweight="bold", zorder=9)
    if Q is not None:
        for h, side in enumerate(SIDES):
            rows = slice(3 * h, 3 * h + 3)
            ax.quiver(
                Q[rows, 0], Q[rows, 1], sc.arrow * N[rows, 0], sc.arrow * N[rows, 1], angles="xy", scale_units="xy",
                scale=1.0, color=NORMAL_COLOUR[side], width=0.004, headwidth=3.5, headlength=4.5, headaxislength=4.0, zorder=5,
            )
        # near side (towards the robot) filled; far side (seen through the object) hollow, on top
        for far in (False, True):
            for k in range(6):
                if (Q[k, 2] < 0.0) != far:
                    continue
                side, finger = SIDES[k // 3], FINGERS[k % 3]
                ax.scatter(
                    Q[k, 0], Q[k, 1], s=FINGER_SIZE[finger] * 0.9, marker=FINGER_MARKER[finger],
                    facecolors="none" if far else HAND_COLOUR[side], edgecolors=HAND_COLOUR[side] if far else "black",
                    linewidths=2.2 if far else 1.3, zorder=7 if far else 6,
                )
                if far:  # a thin dark core line keeps the hollow marker visible on light slices
                    ax.scatter(Q[k, 0], Q[k, 1], s=FINGER_SIZE[finger] * 0.9, marker=FINGER_MARKER[finger], facecolors="none",
                               edgecolors="black", linewidths=0.5, zorder=7)
    for side, pos, ha, va in rv.labels:
        ax.text(*pos, f"{side}\nhand", color=NORMAL_COLOUR[side], fontsize=11, fontweight="bold", ha=ha, va=va,
                zorder=9, linespacing=1.0)
    ax.set_xlim(*rv.xlim)
    ax.set_ylim(*rv.ylim)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.set_xlabel("horizontal, seen from the robot, from O (m)")
    ax.set_ylabel("vertical, seen from the robot, from O (m)")
    ax.set_title("view from the robot side (orthographic, looking along −r)", fontsize=12)
    ax.tick_params(labelsize=9)


def _unit2(v) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return np.asarray(v, float) / n if n > 0 else np.array([1.0, 0.0])


def _draw_side(fig, side_gs, sc: _Scene) -> None:
    """Legend strip along the bottom; slice-level colour bars and the quality box on the right."""
    from matplotlib.colorbar import ColorbarBase
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], ls="", marker=FINGER_MARKER[f], ms=np.sqrt(FINGER_SIZE[f]) * 0.75, mfc=HAND_COLOUR[s], mec="black",
               mew=1.2, label=f"{s} {f}")
        for s in SIDES for f in FINGERS
    ]
    handles += [
        Line2D([], [], color=NORMAL_COLOUR["right"], lw=2.0, marker=">", ms=6, markevery=[1], label="outward normal (right)"),
        Line2D([], [], color=NORMAL_COLOUR["left"], lw=2.0, marker=">", ms=6, markevery=[1], label="outward normal (left)"),
        Line2D([], [], color="black", lw=1.6, ls=(0, (8, 3, 2, 3)), label="approach axis a"),
        Line2D([], [], ls="", marker="P", ms=9, mfc="black", mec="white", label="barycenter O"),
        Line2D([], [], ls="", marker="o", ms=5, mfc=CLOUD_COLOUR, mec="none", label="point cloud (not in a slice)"),
        Line2D([], [], ls="", marker="o", ms=11, mfc="none", mec="#555555", mew=2.0,
               label="hollow (robot view): contact on the far side"),
    ]
    # column-major fill: the first row holds the right hand, the second the left hand
    order = [0, 3, 1, 4, 2, 5, 6, 7, 8, 9, 10, 11]
    fig.legend(handles=[handles[k] for k in order], loc="lower center", bbox_to_anchor=(0.5, 0.005), ncol=6, fontsize=10,
               frameon=True, columnspacing=1.6, handletextpad=0.5, borderpad=0.6)

    for row, hand in ((0, "right"), (1, "left")):
        axc = fig.add_subplot(side_gs[row])
        n = sc.n_levels.get(hand, 0) if sc.ok else 0
        if n <= 0:
            axc.axis("off")
            axc.text(0, 0.5, f"{hand} slices: none", fontsize=9, transform=axc.transAxes)
            continue
        cmap = ListedColormap([sc.slice_colour(hand, k) for k in range(n)])
        norm = BoundaryNorm(np.arange(n + 1) - 0.5, n)
        cb = ColorbarBase(axc, cmap=cmap, norm=norm, orientation="horizontal", ticks=_level_ticks(n))
        cb.ax.tick_params(labelsize=8)
        cb.set_label(f"{hand}-hand slices: level (0 = extreme)", fontsize=9, labelpad=2)

    axt = fig.add_subplot(side_gs[3])
    axt.axis("off")
    axt.text(0.0, 1.0, _summary(sc), transform=axt.transAxes, ha="left", va="top", family="monospace", fontsize=9.5,
             bbox=dict(boxstyle="round,pad=0.5", fc="#f7f7f2", ec="#555555"))


def _level_ticks(n: int) -> list[int]:
    step = max(1, int(np.ceil(n / 8)))
    t = list(range(0, n, step))
    if t[-1] != n - 1:
        if n - 1 - t[-1] < step:
            t.pop()
        t.append(n - 1)
    return t


def _summary(sc: _Scene) -> str:
    r = sc.result
    lines = []
    g = r.grasp
    if g is not None:
        q = g.quality
        lines += [
            f"metric     {q.metric}",
            f"value      {q.value:.4f}",
            f"threshold  {q.threshold:.4f}",
            f"force cl.  {'yes' if q.force_closure else 'no'}",
            f"mu         {q.mu:.2f}",
            f"cone edges {q.cone_edges}",
            f"torque sc. {q.torque_scale_m:.3f} m",
            f"levels     R {g.levels[0]}, L {g.levels[1]}",
        ]
    else:
        lines += ["no grasp found", f"failed at  {r.failed_stage}"]
        pairs = (r.counts or {}).get("pairs_tested")
        if pairs is not None:
            lines.append(f"pairs      {pairs}")
    lines.append(f"points     {r.n_points}")
    if sc.ok:
        lines.append(f"shown      {sc.n_shown}")
    lines.append(f"seed       {r.seed}")
    if sc.ok:
        lines.append(f"arrow len  {sc.arrow:.3f} m")
    return "\n".join(lines)


__all__ = ["plot_contacts"]


# ------------------------------------------------------------------ the robot and the execution
VIEWS = (  # (eye offset from the object, title): from the robot's side, from above-behind, from the right
    (np.array([0.0, -0.45, 0.75]), "from the robot, above"),
    (np.array([0.0, 0.9, 0.9]), "from the far side"),
    (np.array([1.0, 0.2, 0.3]), "from the right"),
)


def render_grasp(mesh, q: np.ndarray, path: str | Path, width: int = 480, height: int = 400) -> Path:
    """Render the robot at joint values ``q`` (RobotModel order) with the object ``mesh``
    (world coordinates) and its table, from three sides side by side, each captioned with its
    view (:data:`VIEWS`), into one PNG."""
    import pybullet as p
    from PIL import Image

    from .robot.world import World

    with World(visuals=True) as w:
        w.load_object(mesh, interior=False)
        k = {"physicsClientId": w.client}
        vis = p.createVisualShape(
            p.GEOM_MESH, vertices=np.asarray(mesh.vertices).tolist(), indices=np.asarray(mesh.faces).ravel().tolist(),
            rgbaColor=[0.85, 0.55, 0.15, 1.0], **k,
        )
        p.createMultiBody(0, -1, vis, **k)
        w.set_q(np.asarray(q, float))
        c = np.asarray(mesh.bounds, float).mean(axis=0)
        imgs = [_captioned(Image.fromarray(w.render(width, height, eye=(c + off).tolist(), target=c.tolist(), fov=50)),
                           title) for off, title in VIEWS]
    path = Path(path)
    Image.fromarray(np.hstack([np.asarray(im) for im in imgs])).save(path)
    return path


def write_gif(frames, path: str | Path, fps: float = 10.0, captions: list[str] | None = None) -> Path:
    """An animated GIF of ``frames`` ((h, w, 3) uint8 arrays) at ``fps``, looping, each with its
    caption (e.g. the phase and time, :func:`execution_captions`) written in its top left corner;
    parent directories are created.  Returns the path."""
    from PIL import Image

    frames = list(frames)
    if not frames:
        raise InputError("write_gif: no frames")
    if captions is not None and len(captions) != len(frames):
        raise InputError(f"write_gif: {len(captions)} captions for {len(frames)} frames")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    if captions is not None:
        imgs = [_captioned(im, c) for im, c in zip(imgs, captions)]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=max(20, int(round(1000.0 / fps))), loop=0)
    return path


def execution_captions(times, phases: dict[str, float]) -> list[str]:
    """``"<phase>  t = 1.23 s"`` for each simulated time, ``phases`` the end time of each phase
    (``Replay.phases``)."""
    ends = list(phases.items())
    out = []
    for t in times:
        name = next((n for n, end in ends if t <= end + 1e-9), ends[-1][0] if ends else "")
        out.append(f"{name}  t = {t:.2f} s")
    return out


def _captioned(img, text: str):
    """``img`` with ``text`` on a dark band at its top (a font scaled to the frame height)."""
    from PIL import ImageDraw, ImageFont

    img = img.convert("RGB")
    size = max(10, img.height // 24)
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1: one bitmap size
        font = ImageFont.load_default()
    d = ImageDraw.Draw(img)
    x0, y0, x1, y1 = d.textbbox((0, 0), text, font=font)
    pad = size // 3
    d.rectangle([0, 0, x1 - x0 + 3 * pad, y1 - y0 + 3 * pad], fill=(25, 25, 25))
    d.text((pad - x0 + pad // 2, pad - y0 + pad // 2), text, fill=(255, 255, 255), font=font)
    return img


def write_frames(frames, out_dir: str | Path, prefix: str = "frame") -> list[Path]:
    """Each frame as ``<out_dir>/<prefix>_0000.png`` ...; returns the paths."""
    from PIL import Image

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, f in enumerate(frames):
        pth = out_dir / f"{prefix}_{i:04d}.png"
        Image.fromarray(np.asarray(f, dtype=np.uint8)).save(pth)
        paths.append(pth)
    return paths
