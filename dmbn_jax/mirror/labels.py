"""Action angles of the published episodes (data2020: the paper robot's own experience), read
from its tracks with the judge's own rules, so that the published data can be the robot's
experience in the mirror study as the twin's collection is:

- a push ('move' folder): the direction of the object's horizontal travel, start to end
  (envs.execute.object_effect), in the robot's frame;
- a grasp: the direction in which the hand approached the object (execution.approach_angle: where
  the endpoint first came down to the object's top + APPROACH_ABOVE_TOP).

The robot's frame: its base yaw in the published world (the object starts at the origin), as the
twin's calibration measured it (envs.scene.SceneConfig().self_base).
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np

from dmbn_jax.mirror import execution
from envs.calibration import read_folders
from envs.execute import object_effect

PUBLISHED_ACTIONS = {"move": "push", "grasp": "grasp"}
FOLDERS = {ours: folder for folder, ours in PUBLISHED_ACTIONS.items()}  # our label -> its folder


@dataclasses.dataclass(frozen=True)
class Labels:
    """The action and angle (rad, the robot's frame; nan: none) of every episode of a dataset,
    in its order: what the judge's library and the gate read as the truth."""

    actions: tuple[str, ...]
    thetas: np.ndarray

    def __post_init__(self):
        if len(self.actions) != len(self.thetas):
            raise ValueError("labels: actions and thetas differ in length")

    @classmethod
    def of(cls, dataset) -> Labels:
        """The dataset's own labels (our collection records each episode's action and angle)."""
        return cls(tuple(dataset.actions), np.asarray(dataset.thetas, np.float64))

    def unlabelled(self, indices) -> np.ndarray:
        """The episodes among `indices` without an angle."""
        idx = np.asarray(indices, np.int64)
        return idx[np.isnan(self.thetas[idx])]


def push_angle(object_pos: np.ndarray, base_yaw: float) -> float:
    """The object's travel direction (rad, the robot's frame); nan if it moved < 1 mm."""
    obj = np.asarray(object_pos, np.float64)
    if np.linalg.norm(obj[-1, :2] - obj[0, :2]) < 1e-3:
        return math.nan
    return float(object_effect(obj, base_yaw)["direction"])


def grasp_angle(
    endpoint: np.ndarray, object_pos: np.ndarray, half_height: float, base_yaw: float
) -> float:
    """The hand's approach direction (rad, the robot's frame; nan if it never came down to the
    object's top): endpoint [T, >= 3] world positions, object_pos [T, 3] (its centre)."""
    obj = np.asarray(object_pos, np.float64)
    top = float(obj[0, 2] + half_height)
    return execution.approach_angle(np.asarray(endpoint)[:, :3], obj[0], top, base_yaw)


def episode_label(
    action: str, endpoint, object_pos, half_height: float, base_yaw: float
) -> tuple[str, float]:
    """(our action, its angle) of one published episode (action: its folder, move | grasp)."""
    if action not in PUBLISHED_ACTIONS:
        raise ValueError(f"unknown published action {action!r}; expected {list(PUBLISHED_ACTIONS)}")
    ours = PUBLISHED_ACTIONS[action]
    if ours == "push":
        return ours, push_angle(object_pos, base_yaw)
    return ours, grasp_angle(endpoint, object_pos, half_height, base_yaw)


def published_labels(src: str | os.PathLike, half_height: float, base_yaw: float) -> list[dict]:
    """One row per published episode under src: demo, folder, action, angle (deg)."""
    rows = []
    for f in read_folders(src, with_images=False):
        action, theta = episode_label(f.action, f.endpoint, f.object_pos, half_height, base_yaw)
        deg = math.degrees(float(execution.wrap(theta))) if not math.isnan(theta) else math.nan
        rows.append({"demo": f.demo, "folder": f.action, "action": action, "angle_deg": deg})
    return rows


def dataset_labels(dataset, half_height: float, base_yaw: float) -> Labels:
    """`Labels` of the imported published data (dmbn_jax/data/reference_import.py: its
    'ee_pose' and 'object_pos' are the endpoint and object tracks), by `episode_label`."""
    missing = sorted({"ee_pose", "object_pos"} - set(dataset.modalities))
    if missing:
        raise ValueError(
            f"{dataset.path} lacks {missing}: the published source needs the imported published "
            "data (experiments/import_reference.py)"
        )
    actions, thetas = [], []
    for i in range(dataset.num_episodes):
        e = dataset.episode(i)
        folder = e.info.get("source_action", FOLDERS.get(e.action, e.action))
        action, theta = episode_label(
            folder, e.arrays["ee_pose"], e.arrays["object_pos"], half_height, base_yaw
        )
        actions.append(action)
        thetas.append(theta)
    return Labels(tuple(actions), np.asarray(thetas, np.float64))
