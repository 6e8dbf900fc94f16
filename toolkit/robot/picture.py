"""A picture of the robot at the grasp, like the paper's Fig. 7 (PyBullet's CPU renderer)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as p

VIEWS = (  # (eye offset from the object, title): from the robot's side, from above-behind, from the right
    (np.array([0.0, -0.45, 0.75]), "from the robot, above"),
    (np.array([0.0, 0.9, 0.9]), "from the far side"),
    (np.array([1.0, 0.2, 0.3]), "from the right"),
)


def render_grasp(mesh, q: np.ndarray, path: str | Path, width: int = 480, height: int = 400) -> Path:
    """Render the robot at joint values ``q`` (RobotModel order) with the object ``mesh``
    (world coordinates) and its table, from three sides, into one PNG."""
    from PIL import Image

    from .world import World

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
        imgs = [w.render(width, height, eye=(c + off).tolist(), target=c.tolist(), fov=50) for off, _ in VIEWS]
    path = Path(path)
    Image.fromarray(np.hstack(imgs)).save(path)
    return path
