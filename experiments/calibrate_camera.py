"""Calibrates our scene to the published frames: robot base, camera, object, table, start pose.

python -m experiments.calibrate_camera --src=<data2020> [--overwrite] [--out=<file>]

Fits on the training demos (0-39, the authors' split) and checks on the held-out ones (40-49);
prints one table: the base-pose residuals (UR5 and, for the record, UR10 kinematics), the
camera's reprojection error of the object's centroid (median and 90th percentile, target
median <= 2 px), the table edges' residuals, the object's size, and the robot-silhouette IoU
that picked the field of view and the object's lift. With --overwrite it writes the result to
the scene defaults (--out, default assets/calibration.json; atomic), the fit recorded beside it.
The fit is envs/camera_fit.py (method: envs/calibration.py).
"""

# isort: off
from envs import replay  # noqa: F401  first: it picks the GL backend before anything imports mujoco

# isort: on
import json
import os
import pathlib
import time
import uuid

from absl import app, flags

from dmbn_jax.data import reference_paths
from envs import camera_fit
from envs.scene import CALIBRATION_FILE
from experiments import entry

_SRC = flags.DEFINE_string("src", "", "published data (data2020); '' = the default locations")
_OUT = flags.DEFINE_string("out", str(CALIBRATION_FILE), "calibration file to write")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "replace --out with the new calibration")
_TRAIN = flags.DEFINE_string("train_demos", "0-39", "demos fitted on (a-b range)")
_HELD_OUT = flags.DEFINE_string("held_out_demos", "40-49", "demos only checked on")
_REFINE = flags.DEFINE_bool("refine", True, "pick fovy and the object's lift by robot IoU")
_IOU_FOLDERS = flags.DEFINE_integer("iou_folders", 12, "training folders in the IoU objective")
_IOU_EVERY = flags.DEFINE_integer("iou_every", 4, "every k-th row of those folders")


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    out = pathlib.Path(_OUT.value)
    src = reference_paths.find_reference_src(
        _SRC.value, given_as="--src", missing="no --src", hint=reference_paths.SRC_FLAG_HINT
    )
    camera_fit.demo_range(_TRAIN.value), camera_fit.demo_range(_HELD_OUT.value)  # checked first
    if out.exists() and not _OVERWRITE.value:
        print(f"calibrate_camera: {out} exists; printing only (--overwrite replaces it)")
    t0 = time.perf_counter()
    record = camera_fit.calibrate(
        src,
        _TRAIN.value,
        _HELD_OUT.value,
        previous_file=out if out.exists() else CALIBRATION_FILE,
        refine=_REFINE.value,
        iou_folders=_IOU_FOLDERS.value,
        iou_every=_IOU_EVERY.value,
    )
    print(camera_fit.format_record(record, time.perf_counter() - t0))
    if _OVERWRITE.value or not out.exists():
        tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex[:8]}.tmp")
        tmp.write_text(json.dumps(record, indent=1) + "\n")
        os.replace(tmp, out)
        print(f"wrote {out}")


if __name__ == "__main__":
    entry.run(main)
