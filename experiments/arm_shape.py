"""Why the robot-silhouette IoU prefers a wider field of view than the table: our arm's parts
against the published silhouettes, at the table-only camera and at the calibrated one.

python -m experiments.arm_shape [--src=<data2020>] [--demos=0,10,20,30,45] [--every=4]
    [--fovys=53,55,57] [--search=none|table|current] [--out=<file.json>] [--overwrite]

Fits the table-only camera (the object's centroids and the table's edges, fovy free, lift 0:
`camera_fit.table_camera` on the training demos 0-39, a few minutes), replays the published
joints of --demos (every --every-th row) at it and at assets/calibration.json's camera, and
prints `arm_shape.diagnose` / `part_shifts` for both; then the median robot IoU at cameras
refitted to the table (the object at the calibrated lift) with fovy free and held at each of
--fovys (the IoU-vs-fov curve), for the arm shapes in the scene (`robot.ARM_SHAPE`), the
earlier ones (`robot.ArmShape()`) and the one --search found (if any). --search runs
`arm_shape.search_shape` scored at that camera on the training demos among --demos.
"""

# isort: off
from envs import replay  # noqa: F401  first: it picks the GL backend before anything imports mujoco

# isort: on
import dataclasses
import json
import os
import pathlib
import time
import uuid

import numpy as np
from absl import app, flags

from dmbn_jax.data import reference_paths
from envs import arm_shape, camera_fit, robot
from envs import calibration as cal
from envs.replay_report import TRAIN, published_base
from envs.scene import build_scene, load_calibration, scene_config
from experiments import entry

_SRC = flags.DEFINE_string("src", "", "published data (data2020); '' = the default locations")
_DEMOS = flags.DEFINE_list("demos", ["0", "10", "20", "30", "45"], "demos replayed")
_EVERY = flags.DEFINE_integer("every", 4, "every k-th row")
_FOVYS = flags.DEFINE_list("fovys", ["53", "55", "57"], "fovy (deg) of the IoU-vs-fov curve")
_SEARCH = flags.DEFINE_enum("search", "none", ["none", "table", "current"], "shape search at")
_OUT = flags.DEFINE_string("out", "", "write the results here (json; '' = do not)")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "replace --out")

CAMERA_KEYS = ("camera_pos", "camera_xyaxes", "camera_fovy", "object_radius", "object_half_height")


def current_camera() -> dict:
    s = load_calibration()["scene"]
    return {k: s[k] for k in CAMERA_KEYS} | {"lift": load_calibration()["published"]["object_lift"]}


def replay_at(camera: dict, folders, shape: robot.ArmShape, labels: bool) -> arm_shape.PartReplay:
    base, _ = published_base()
    model, info = build_scene(scene_config("default", **{k: camera[k] for k in CAMERA_KEYS}), shape)
    return arm_shape.part_replay(model, info, base, camera["lift"], folders, _EVERY.value, labels)


def median_iou(camera: dict, folders, shape: robot.ArmShape) -> float:
    rep = replay_at(camera, folders, shape, labels=False)
    return float(
        np.median(replay.iou(replay.robot_mask(rep.published), replay.robot_mask(rep.ours)))
    )


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    try:
        demos = {int(d) for d in _DEMOS.value}
        fovys = [float(v) for v in _FOVYS.value]
    except ValueError as err:
        raise ValueError(f"--demos and --fovys must be numbers: {err}") from err
    if _EVERY.value < 1:
        raise ValueError(f"--every must be >= 1, got {_EVERY.value}")
    out = pathlib.Path(_OUT.value) if _OUT.value else None
    if out and out.exists() and not _OVERWRITE.value:
        raise FileExistsError(f"{out} exists; pass --overwrite to replace it")
    src = reference_paths.find_reference_src(
        _SRC.value, given_as="--src", missing="no --src", hint=reference_paths.SRC_FLAG_HINT
    )
    t0 = time.perf_counter()
    problem = camera_fit.table_problem(list(cal.read_folders(src, demos=set(TRAIN))))
    table = camera_fit.table_camera(problem) | {"lift": 0.0}
    print(f"table-only camera: fovy {table['camera_fovy']:.2f} deg, centroid median"
          f" {table['centroid_median_px']:.3f} px, table {table['table_median_px']:.3f} px"
          f" ({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    cameras = {"table-only": table, "calibrated": current_camera()}
    folders = list(cal.read_folders(src, demos=demos))
    record: dict = {
        "demos": sorted(demos),
        "every": _EVERY.value,
        "shape": dataclasses.asdict(robot.ARM_SHAPE),
    }
    for name, cam in cameras.items():
        rep = replay_at(cam, folders, robot.ARM_SHAPE, labels=True)
        d, shifts = arm_shape.diagnose(rep), arm_shape.part_shifts(rep)
        print(
            arm_shape.format_diagnosis(f"{name} camera (fovy {cam['camera_fovy']:.2f})", d, shifts)
        )
        record[name] = {
            "fovy": cam["camera_fovy"],
            "diagnosis": d,
            "shifts": {k: v | {"shift": list(v["shift"])} for k, v in shifts.items()},
        }
    # the object's lift does not move the table-only fovy (it raises the table and the object
    # together: the camera follows); the curve uses the calibrated lift
    lift = cameras["calibrated"]["lift"]
    cam = camera_fit.table_camera(problem, lift, None, table["camera"]) | {"lift": lift}
    cameras["table-only, calibrated lift"] = cam
    for k in fovys:
        cam = camera_fit.table_camera(problem, lift, k, table["camera"]) | {"lift": lift}
        cameras[f"table, fovy {k:g}"] = cam
        print(
            f"fovy {k:g}: centroid median {cam['centroid_median_px']:.3f} px,"
            f" table {cam['table_median_px']:.3f} px",
            flush=True,
        )
    if _SEARCH.value != "none":
        cam = cameras["table-only" if _SEARCH.value == "table" else "calibrated"]
        train = [f for f in folders if f.demo in TRAIN]
        shape, best = arm_shape.search_shape(lambda s: median_iou(cam, train, s), robot.ArmShape())
        print(f"searched at the {_SEARCH.value} camera: {shape} (IoU {best:.4f})")
        record["searched"] = {
            "camera": _SEARCH.value,
            "shape": dataclasses.asdict(shape),
            "iou": best,
        }
    shapes = {"before": robot.ArmShape(), "scene": robot.ARM_SHAPE}
    if _SEARCH.value != "none":
        shapes["searched"] = shape
    curve = {
        s: {c: median_iou(cam, folders, sh) for c, cam in cameras.items()}
        for s, sh in shapes.items()
    }
    print(f"median robot IoU by camera (table-only: lift 0; the others: lift {lift:.4f})")
    for s, row in curve.items():
        print(
            f"  {s:<9}"
            + " | ".join(f"{c} {cameras[c]['camera_fovy']:.2f}: {v:.3f}" for c, v in row.items())
        )
    record["iou_vs_camera"] = {
        s: {c: {"fovy": cameras[c]["camera_fovy"], "iou": v} for c, v in row.items()}
        for s, row in curve.items()
    }
    print(f"({time.perf_counter() - t0:.0f} s)")
    if out:
        tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex[:8]}.tmp")
        tmp.write_text(json.dumps(record, indent=1, default=float) + "\n")
        os.replace(tmp, out)
        print(f"wrote {out}")


if __name__ == "__main__":
    entry.run(main)
