"""The replay of the published joint trajectories on our arm, compared frame by frame with the
published frames: the table and figure ``python -m experiments.replay_reference`` writes.
Kinematic replay (physics off) in the calibrated default scene (envs/replay.py)."""

# isort: off
from envs import replay  # first: it picks the GL backend before anything imports mujoco

# isort: on
import pathlib
from collections.abc import Sequence

import numpy as np

from envs import calibration as cal
from envs import robot
from envs.contact_sheet import frame_indices, grid
from envs.render import RenderSettings, StateRenderer
from envs.scene import build_scene, load_calibration, scene_config

TRAIN = range(0, 40)
IOU_TARGET, AREA_TOLERANCE = 0.7, 0.25


def published_base() -> tuple[cal.BasePose, float]:
    """The calibrated base pose in the published world and the object's lift."""
    p = load_calibration()["published"]
    return cal.BasePose(np.asarray(p["base_pos"]), p["base_yaw"], p["tool"], 0, 0, 0), p[
        "object_lift"
    ]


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
    pixels = {name: row for name, row in table.items() if "image_mse_median" in row}
    if pixels:
        lines.append(replay.format_pixel_table(pixels))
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


def replay_report(
    src: pathlib.Path,
    every: int = 1,
    figure_episodes: Sequence[str] = (),
    demos: set[int] | None = None,
    overrides: dict | None = None,
    lift: float | None = None,
    arm_shape: robot.ArmShape = robot.ARM_SHAPE,
) -> tuple[dict[str, dict], np.ndarray]:
    """(table, figure) of the replay of the published episodes at ``src`` (``demos``, default
    all; every ``every``-th row): demos -> ``summarize`` of its episodes and
    ``replay.pixel_summary`` of its frames ('train (0-39)', 'held out' where there are any,
    'all'), and the ``figure`` [H, W, 3] uint8 of the ``figure_episodes`` ('<demo>/<action>').
    overrides: scene_config fields (e.g. another camera), lift: the object's lift (default the
    calibrated one), arm_shape: the arm's link sizes."""
    base, calibrated_lift = published_base()
    lift = calibrated_lift if lift is None else lift
    model, info = build_scene(scene_config("default", **(overrides or {})), arm_shape)
    rows, drawn = {"train": [], "held_out": []}, {}
    comparisons = {"train": [], "held_out": []}
    with StateRenderer(model, info.camera, RenderSettings(128, 128)) as renderer:
        for f in cal.read_folders(src, demos=demos):
            pub, ours, c = replay.compare_folder(model, info, base, lift, f, every, renderer)
            group = "train" if f.demo in TRAIN else "held_out"
            rows[group].append(dataclass_dict(c))
            comparisons[group].append(c)
            if f"{f.demo}/{f.action}" in figure_episodes:
                drawn[f"{f.demo}/{f.action}"] = (pub, ours)
    groups = {"train (0-39)": ["train"], "held out": ["held_out"], "all": ["train", "held_out"]}
    table = {}
    for name, keys in groups.items():
        if any(rows[k] for k in keys):
            row_sum = summarize([r for k in keys for r in rows[k]])
            table[name] = row_sum | replay.pixel_summary([c for k in keys for c in comparisons[k]])
    return table, figure(drawn)


def dataclass_dict(c: replay.FrameComparison) -> dict[str, np.ndarray]:
    return {k: getattr(c, k) for k in ("iou", "centroid_error", "area_published", "area_ours")}
