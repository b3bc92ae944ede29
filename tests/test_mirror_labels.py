"""Published-source labels: angles recovered from synthetic object and endpoint tracks of known
angle, in the robot's frame; and, where ../shared is there, every published episode labelled."""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest

from dmbn_jax.mirror import execution
from dmbn_jax.mirror import labels as mirror_labels

HALF = 0.06
Z = 0.915  # the object's centre


def _push(world_deg: float, steps: int = 40) -> np.ndarray:
    a = math.radians(world_deg)
    s = np.clip(np.linspace(-0.5, 1.0, steps), 0, None)[:, None] * 0.3
    return np.concatenate([s * [math.cos(a), math.sin(a)], np.full((steps, 1), Z)], 1)


def _grasp(world_from_deg: float, steps: int = 40):
    """The hand comes in from world direction world_from (deg) to above the object, then down;
    the object is lifted at the end."""
    a = math.radians(world_from_deg)
    start = np.array([0.4 * math.cos(a), 0.4 * math.sin(a), Z + 0.3])
    above = np.array([0.12 * math.cos(a), 0.12 * math.sin(a), Z + HALF + 0.01])
    touch = np.array([0.03 * math.cos(a), 0.03 * math.sin(a), Z])
    tcp = np.concatenate(
        [np.linspace(start, above, steps // 2), np.linspace(above, touch, steps - steps // 2)]
    )
    obj = np.zeros((steps, 3))
    obj[:, 2] = Z
    obj[-5:, 2] += np.linspace(0.05, 0.25, 5)
    return tcp, obj


@pytest.mark.parametrize("yaw", [0.0, 1.2, -2.5])
@pytest.mark.parametrize("world", [0.0, 75.0, 180.0, -120.0])
def test_push_and_grasp_angles_from_synthetic_tracks(yaw, world):
    theta = mirror_labels.push_angle(_push(world), yaw)
    assert execution.angle_between(theta, math.radians(world) - yaw) < 1e-6
    tcp, obj = _grasp(world)
    # the hand approaches along world + 180 (from its side towards the object)
    want = math.radians(world) + math.pi - yaw
    label = mirror_labels.episode_label("grasp", tcp, obj, HALF, yaw)
    assert label[0] == "grasp" and execution.angle_between(label[1], want) < math.radians(2)
    assert mirror_labels.episode_label("move", tcp, _push(world), HALF, yaw)[0] == "push"


def test_unmoved_object_and_a_hand_that_never_comes_down_have_no_angle():
    still = np.tile([0.0, 0.0, Z], (10, 1))
    assert math.isnan(mirror_labels.push_angle(still, 0.0))
    high = np.tile([0.2, 0.0, Z + 0.5], (10, 1))
    assert math.isnan(mirror_labels.grasp_angle(high, still, HALF, 0.0))
    with pytest.raises(ValueError, match="published action"):
        mirror_labels.episode_label("wave", high, still, HALF, 0.0)


SRC = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "reference_data" / "data2020"


@pytest.mark.skipif(not SRC.is_dir(), reason="needs ../shared/reference_data/data2020")
def test_every_published_episode_gets_a_label():
    from envs.scene import SceneConfig

    c = SceneConfig()
    rows = mirror_labels.published_labels(SRC, c.object_half_height, c.self_base[2])
    assert len(rows) == 100 and {r["action"] for r in rows} == {"push", "grasp"}
    angles = np.array([r["angle_deg"] for r in rows])
    assert np.isfinite(angles).mean() >= 0.9
    assert np.ptp(angles[np.isfinite(angles)]) > 180  # all around the object, as recorded
