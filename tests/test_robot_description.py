"""The hand figures in urdf/adars.yaml are what forward kinematics of the vendor Allegro URDF gives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from toolkit.robot.description import default_description


def _allegro_urdf() -> Path:
    from toolkit.robot.urdf import example_robot_data_dir

    return example_robot_data_dir() / "robots/allegro_hand_description/urdf/allegro_right_hand.urdf"


@pytest.fixture(scope="module")
def tips():
    yourdfpy = pytest.importorskip("yourdfpy")
    u = yourdfpy.URDF.load(str(_allegro_urdf()), load_meshes=False, build_scene_graph=True)
    names = u.actuated_joint_names
    lo = np.array([u.joint_map[n].limit.lower for n in names])
    hi = np.array([u.joint_map[n].limit.upper for n in names])
    rng = np.random.default_rng(0)
    links = {"index": "link_3.0_tip", "middle": "link_7.0_tip", "thumb": "link_15.0_tip"}
    out = {k: [] for k in links}
    for _ in range(1500):
        u.update_cfg(rng.uniform(lo, hi))
        for k, link in links.items():
            out[k].append(u.get_transform(link, "palm_link")[:3, 3])
    return {k: np.array(v) for k, v in out.items()}


def test_fingertip_distance_limits_are_the_p95_of_the_workspace(tips):
    h = default_description().hand
    for (a, b), limit in {("thumb", "index"): h.d_max_thumb_index_m, ("thumb", "middle"): h.d_max_thumb_middle_m}.items():
        d = np.linalg.norm(tips[a] - tips[b], axis=1)
        assert np.percentile(d, 95) == pytest.approx(limit, rel=0.08)
        assert limit < d.max()
    d_im = np.linalg.norm(tips["index"] - tips["middle"], axis=1)
    assert h.d_max_index_middle_m <= np.percentile(d_im, 95)  # capped below the p95 on purpose
    assert h.d_min_m > np.percentile(d_im, 0)


def test_triangle_area_and_finger_length(tips):
    h = default_description().hand
    area = 0.5 * np.linalg.norm(np.cross(tips["index"] - tips["thumb"], tips["middle"] - tips["thumb"]), axis=1)
    assert np.percentile(area, 95) == pytest.approx(h.area_max_m2, rel=0.1)
    assert np.linalg.norm(tips["middle"], axis=1).max() == pytest.approx(h.finger_length_m, rel=0.03)


def test_v_and_robot_point_come_from_the_arm_bases():
    d = default_description()
    assert np.allclose(d.v, [1.0, 0.0, 0.0])
    assert np.allclose(d.robot_point, [0.0, 0.0, 0.6099])
    # the robot faces +y: its right arm (at +x) is on its right
    assert d.object_position[1] > 0
