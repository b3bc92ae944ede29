"""Replays the published joint trajectories on our arm and compares the frames with theirs.

python -m experiments.replay_reference [--src=<data2020>] [--workdir=runs/replay] [--overwrite]

Kinematic replay (physics off) in the calibrated default scene (envs/replay_report.py): per
published frame, the robot-silhouette IoU, the object-centroid error and the object's pixel
area, ours and published. Prints a table (training demos 0-39, on which the camera was
calibrated; held-out demos 40-49; all) with the targets (median IoU >= 0.7, object area within
+-25 %), and writes <workdir>/replay.png (published | ours | overlay, for a few episodes) and
replay.json.
"""

# isort: off
from envs import replay  # noqa: F401  first: it picks the GL backend before anything imports mujoco

# isort: on
import json
import os
import pathlib
import uuid

from absl import app, flags

from dmbn_jax.data import reference_paths
from envs import replay_report
from envs.contact_sheet import save_png
from experiments import entry

_SRC = flags.DEFINE_string("src", "", "published data (data2020); '' = the default locations")
_WORKDIR = flags.DEFINE_string("workdir", "runs/replay", "where replay.png / replay.json go")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "replace an existing replay.png / .json")
_EVERY = flags.DEFINE_integer("every", 1, "compare every k-th row")
_FIGURE = flags.DEFINE_list("figure", ["3/move", "12/grasp", "45/move"], "episodes drawn")


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    workdir = pathlib.Path(_WORKDIR.value)
    src = reference_paths.find_reference_src(
        _SRC.value, given_as="--src", missing="no --src", hint=reference_paths.SRC_FLAG_HINT
    )
    if _EVERY.value < 1:
        raise ValueError(f"--every must be >= 1, got {_EVERY.value}")
    for name in ("replay.png", "replay.json"):
        if (workdir / name).exists() and not _OVERWRITE.value:
            raise FileExistsError(f"{workdir / name} exists; pass --overwrite to replace it")
    table, image = replay_report.replay_report(src, _EVERY.value, _FIGURE.value)
    print(replay_report.format_table(table))
    workdir.mkdir(parents=True, exist_ok=True)
    save_png(image, workdir / "replay.png")
    tmp = workdir / f".replay.json.{uuid.uuid4().hex[:8]}.tmp"
    tmp.write_text(json.dumps(table, indent=1) + "\n")
    os.replace(tmp, workdir / "replay.json")
    print(f"wrote {workdir / 'replay.png'} and {workdir / 'replay.json'}")


if __name__ == "__main__":
    entry.run(main)
