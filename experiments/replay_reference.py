"""Replays the published joint trajectories on our arm and compares the frames with theirs.

python -m experiments.replay_reference [--src=<data2020>] [--workdir=runs/replay] [--overwrite]

Kinematic replay (physics off) in the calibrated default scene (envs/replay.py): per published
frame, the robot-silhouette IoU, the object-centroid error and the object's pixel area, ours and
published. Prints a table (training demos 0-39, on which the camera was calibrated; held-out
demos 40-49; all) with the targets (median IoU >= 0.7, object area within +-25 %), and writes
<workdir>/replay.png (published | ours | overlay, for a few episodes) and replay.json.
"""

# isort: off
from envs import replay  # first: it picks the GL backend before anything imports mujoco

# isort: on
import json
import os
import pathlib
import sys
import uuid

import numpy as np
from absl import app, flags

from dmbn_jax.data import reference_paths
from envs import calibration as cal
from envs.contact_sheet import frame_indices, grid, save_png
from envs.render import RenderSettings, StateRenderer
from envs.scene import build_scene, scene_config
from experiments import entry

_SRC = flags.DEFINE_string("src", "", "published data (data2020); '' = the default locations")
_WORKDIR = flags.DEFINE_string("workdir", "runs/replay", "where replay.png / replay.json go")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "replace an existing replay.png / .json")
_EVERY = flags.DEFINE_integer("every", 1, "compare every k-th row")
_FIGURE = flags.DEFINE_list("figure", ["3/move", "12/grasp", "45/move"], "episodes drawn")
_DEMOS = flags.DEFINE_string("demos", "0-49", "demos replayed (a-b range)")

TRAIN = range(0, 40)
IOU_TARGET, AREA_TOLERANCE = 0.7, 0.25


def summarize(rows: list[dict]) -> dict:
    iou = np.concatenate([r["iou"] for r in rows])
    err = np.concatenate([r["centroid_error"] for r in rows])
    a_pub = np.concatenate([r["area_published"] for r in rows])
    a_our = np.concatenate([r["area_ours"] for r in rows])
    both = ~np.isnan(err)
    return {
        "episodes": len(rows),
        "frames": int(iou.size),
        "iou_median": float(np.median(iou)),
        "iou_p10": float(np.percentile(iou, 10)),
        "centroid_median_px": float(np.nanmedian(err)) if both.any() else float("nan"),
        "centroid_p90_px": float(np.nanpercentile(err, 90)) if both.any() else float("nan"),
        "area_published_px": float(np.median(a_pub[both])) if both.any() else 0.0,
        "area_ours_px": float(np.median(a_our[both])) if both.any() else 0.0,
        "hidden_published": float(np.mean(a_pub < replay.MIN_VISIBLE)),
        "hidden_ours": float(np.mean(a_our < replay.MIN_VISIBLE)),
    }


def format_table(table: dict[str, dict]) -> str:
    head = (
        f"{'demos':<14}{'eps':>5}{'frames':>8}{'IoU med':>9}{'IoU p10':>9}{'centroid px':>13}"
        f"{'area pub':>10}{'area ours':>11}{'ratio':>7}{'hidden pub/ours':>17}"
    )
    lines = [head]
    for name, s in table.items():
        ratio = s["area_ours_px"] / max(s["area_published_px"], 1e-9)
        lines.append(
            f"{name:<14}{s['episodes']:>5}{s['frames']:>8}{s['iou_median']:>9.3f}"
            f"{s['iou_p10']:>9.3f}{s['centroid_median_px']:>6.2f}/{s['centroid_p90_px']:<6.2f}"
            f"{s['area_published_px']:>10.0f}{s['area_ours_px']:>11.0f}{ratio:>7.2f}"
            f"{100 * s['hidden_published']:>8.1f}%/{100 * s['hidden_ours']:.1f}%"
        )
    s = table["all"]
    ratio = s["area_ours_px"] / max(s["area_published_px"], 1e-9)
    met = lambda ok: "met" if ok else "NOT met"  # noqa: E731
    lines.append(
        f"targets: median IoU >= {IOU_TARGET} ({met(s['iou_median'] >= IOU_TARGET)}), object area"
        f" within +-{100 * AREA_TOLERANCE:.0f} % ({met(abs(ratio - 1) <= AREA_TOLERANCE)});"
        " centroid px = median/p90"
    )
    return "\n".join(lines)


def figure(pairs: dict[str, tuple[np.ndarray, np.ndarray]], n: int = 6) -> np.ndarray:
    """Rows per episode: published, ours, overlay (white both, red ours only, blue theirs)."""
    cells, labels = [], []
    for name, (pub, ours) in pairs.items():
        idx = frame_indices(len(pub), n)
        a, b = replay.robot_mask(ours[idx]), replay.robot_mask(pub[idx])
        over = np.zeros((*a.shape, 3), np.uint8)
        over[a & b], over[a & ~b], over[b & ~a] = (255, 255, 255), (255, 70, 70), (70, 150, 255)
        cells += [list(pub[idx]), list(ours[idx]), list(over)]
        labels += [f"{name}\npublished", f"{name}\nours (replay)", f"{name}\nrobot overlay"]
    return grid(cells, labels, [f"{100 * k // (n - 1)}%" for k in range(n)], "replay")


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    workdir = pathlib.Path(_WORKDIR.value)
    try:
        src = reference_paths.find_reference_src(
            _SRC.value, given_as="--src", missing="no --src", hint=reference_paths.SRC_FLAG_HINT
        )
        lo, _, hi = _DEMOS.value.partition("-")
        if not (lo.isdigit() and (hi or lo).isdigit()):
            raise ValueError(f"--demos must look like 0-49, got {_DEMOS.value!r}")
        demos = set(range(int(lo), int(hi or lo) + 1))
        if _EVERY.value < 1:
            raise ValueError(f"--every must be >= 1, got {_EVERY.value}")
        for name in ("replay.png", "replay.json"):
            if (workdir / name).exists() and not _OVERWRITE.value:
                raise FileExistsError(f"{workdir / name} exists; pass --overwrite to replace it")
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        sys.exit(f"replay_reference: {err}")
    base, lift = replay.published_base()
    model, info = build_scene(scene_config("default"))
    rows, drawn = {"train": [], "held_out": []}, {}
    comparisons = {"train": [], "held_out": []}
    with StateRenderer(model, info.camera, RenderSettings(128, 128)) as renderer:
        for f in cal.read_folders(src, demos=demos):
            pub, ours, c = replay.compare_folder(model, info, base, lift, f, _EVERY.value, renderer)
            rows["train" if f.demo in TRAIN else "held_out"].append(dataclass_dict(c))
            comparisons["train" if f.demo in TRAIN else "held_out"].append(c)
            if f"{f.demo}/{f.action}" in _FIGURE.value:
                drawn[f"{f.demo}/{f.action}"] = (pub, ours)
    groups = {"train (0-39)": "train", "held out": "held_out"}
    groups = {name: key for name, key in groups.items() if rows[key]}  # --demos may leave one
    table = {name: summarize(rows[key]) for name, key in groups.items()}
    table["all"] = summarize(rows["train"] + rows["held_out"])
    print(format_table(table))
    pixels = {name: replay.pixel_summary(comparisons[key]) for name, key in groups.items()}
    pixels["all"] = replay.pixel_summary(comparisons["train"] + comparisons["held_out"])
    print(replay.format_pixel_table(pixels))
    table = {name: {**table[name], **pixels[name]} for name in table}
    workdir.mkdir(parents=True, exist_ok=True)
    if drawn:  # the --figure episodes among --demos
        save_png(figure(drawn), workdir / "replay.png")
    tmp = workdir / f".replay.json.{uuid.uuid4().hex[:8]}.tmp"
    tmp.write_text(json.dumps(table, indent=1) + "\n")
    os.replace(tmp, workdir / "replay.json")
    print(f"wrote {workdir / 'replay.png'} and {workdir / 'replay.json'}")


def dataclass_dict(c: replay.FrameComparison) -> dict[str, np.ndarray]:
    return {k: getattr(c, k) for k in ("iou", "centroid_error", "area_published", "area_ours")}


if __name__ == "__main__":
    entry.run(main)
