"""Arm link sizes (robot.ArmShape) reach the built model; the silhouette diagnosis counts and
locates what differs."""

import dataclasses

import numpy as np
import pytest

from envs import arm_shape, robot
from envs.scene import build_scene, scene_config


def _link_sizes(model, link: str) -> list[np.ndarray]:
    body = model.body(f"self_{link}").id
    return [model.geom_size[g] for g in range(model.ngeom) if model.geom_bodyid[g] == body]


def test_arm_shape_sizes_are_applied_to_the_built_model():
    base = robot.ARM_SHAPE
    shape = dataclasses.replace(
        base,
        housing_radius=(*base.housing_radius[:2], 0.07, *base.housing_radius[3:]),
        housing_length=(*base.housing_length[:2], 1.2, *base.housing_length[3:]),
        forearm_radius=0.03,
    )
    m0, _ = build_scene(scene_config("default", image_size=32))
    m1, _ = build_scene(scene_config("default", image_size=32), shape)
    # link 3: its dark housing (radius, half span), the forearm tube, their collision capsules
    before, after = _link_sizes(m0, "link_3"), _link_sizes(m1, "link_3")
    housing1 = after[0]
    span = robot.SHOULDER_OFFSET - robot.FOREARM_OFFSET + 0.9 * 0.07  # axis to axis + ends
    assert housing1[0] == pytest.approx(0.07)
    assert housing1[1] == pytest.approx(1.2 * span / 2 - 0.02)  # less the two 2 cm caps
    assert any(s[0] == pytest.approx(0.03) for s in after)  # the tube and its capsule
    assert not any(s[0] == pytest.approx(0.03) for s in before)
    col = m1.geom("self_link_3_col0").size[0]
    assert col == pytest.approx(0.07)
    # the joints stay where the DH table puts them
    np.testing.assert_allclose(m0.body_pos, m1.body_pos)


def test_bad_arm_shape_is_refused():
    with pytest.raises(ValueError, match="housing_radius"):
        robot.ArmShape(housing_radius=(0.06,) * 5)
    with pytest.raises(ValueError, match="tube radii"):
        robot.ArmShape(forearm_radius=-0.01)


def test_diagnosis_separates_a_misplaced_part_from_a_fat_one():
    n, size = 3, 32
    pub = np.zeros((n, size, size, 3), np.uint8)
    pub[:, 10:20, 10:14] = 200  # a tube, 4 px wide
    ours = np.zeros_like(pub)
    ours[:, 13:23, 10:14] = 200  # the same tube drawn 3 rows lower
    labels = np.where(ours[..., 0] > 0, 0, -1)
    rep = arm_shape.PartReplay(pub, ours, labels, ["link_3 tube"])
    d = arm_shape.diagnose(rep)
    assert d["area_ratio"] == pytest.approx(1.0)
    assert d["parts"]["link_3 tube"]["fp"] == n * 3 * 4
    assert d["parts"]["link_3 tube"]["fn"] == n * 3 * 4
    shift = arm_shape.part_shifts(rep, reach=4, min_px=1)["link_3 tube"]
    assert shift["shift"] == (-3, 0) and shift["inside_shifted"] == pytest.approx(1.0)
    fat = np.zeros_like(pub)
    fat[:, 10:20, 9:15] = 200  # a tube 2 px too wide: only edge false positives
    d = arm_shape.diagnose(
        arm_shape.PartReplay(pub, fat, np.where(fat[..., 0] > 0, 0, -1), ["link_3 tube"])
    )
    p = d["parts"]["link_3 tube"]
    assert p["fp"] == p["fp_edge"] == n * 10 * 2 and p["fn"] == 0
    assert d["row_width_ratio"] == pytest.approx(1.5)
