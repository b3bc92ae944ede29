"""Where our replayed robot silhouette and the published one differ, part by part.

The replay (envs/replay.py) renders our arm driven by the published joints; `part_masks`
labels each of our robot pixels with the part that drew it (the segmentation render: base,
link_i housing / tube, hand). `diagnose` sets our robot mask (`replay.robot_mask`) against the
published one: areas, per-row widths and per-column heights, false positives (ours only, given
to the part that drew them) and false negatives (theirs only, given to the part of our nearest
robot pixel), each split into edge pixels (within EDGE_PX of the other mask: a size or outline
error) and the rest (a placement or length error). `part_shifts`: the image shift that puts
most of each part's pixels inside the published mask (a part that needs a shift is misplaced
on screen, not mis-sized). `search_shape`: a coordinate search of `robot.ArmShape` groups by
the median robot IoU.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

# isort: off
from envs import replay  # first: picks the GL backend

# isort: on
import mujoco
import numpy as np
import scipy.ndimage as ndi

from envs import robot
from envs.calibration import BasePose, Folder
from envs.render import RenderSettings, StateRenderer
from envs.scene import SceneInfo

EDGE_PX = 1.5
GREY_RGB = np.array([0.78, 0.78, 0.79])  # robot.GREY: the tubes


def part_names(model: mujoco.MjModel) -> list[str]:
    """Per geom id: 'base', 'link_<i> housing', 'link_<i> tube', 'hand' or 'scene'."""
    names = []
    for g in range(model.ngeom):
        body = model.body(model.geom_bodyid[g]).name.removeprefix("self_")
        if body.startswith(("hand", "finger")):
            names.append("hand")
        elif body == "base":
            names.append("base")
        elif body.startswith("link_"):
            tube = np.allclose(model.geom_rgba[g][:3], GREY_RGB, atol=0.01)
            names.append(f"{body} {'tube' if tube else 'housing'}")
        else:
            names.append("scene")
    return names


@dataclasses.dataclass(frozen=True)
class PartReplay:
    """Published and our frames [N, H, W, 3] and our part label per pixel [N, H, W] (an index
    into `parts`; -1 background)."""

    published: np.ndarray
    ours: np.ndarray
    labels: np.ndarray
    parts: list[str]


def part_replay(
    model: mujoco.MjModel,
    info: SceneInfo,
    base: BasePose,
    lift: float,
    folders: list[Folder],
    every: int,
    with_labels: bool = True,
) -> PartReplay:
    """The replay of every `every`-th row of `folders`, with part labels (segmentation)."""
    names = part_names(model)
    parts = sorted(set(names))
    to_part = np.array([parts.index(n) for n in names] + [-1])  # geom id -1 -> background
    pubs, ours, labels = [], [], []
    size = folders[0].images.shape[1]
    with StateRenderer(model, info.camera, RenderSettings(size, size)) as r:
        for f in folders:
            rows = np.arange(0, len(f.joint), every)
            qpos = replay.replay_states(info, base, lift, f, rows)
            ours.append(r.render(qpos))
            pubs.append(f.images[rows])
            for q in qpos if with_labels else ():
                seg = r.segmentation(q)
                geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
                labels.append(to_part[geom])
    lab = np.stack(labels) if labels else np.zeros((0,), np.int64)
    return PartReplay(np.concatenate(pubs), np.concatenate(ours), lab, parts)


def _median_ratio(a: np.ndarray, b: np.ndarray) -> float:
    both = (a > 0) & (b > 0)
    return float(np.median(a[both] / b[both])) if both.any() else float("nan")


def diagnose(rep: PartReplay) -> dict:
    """Summary (IoU, areas, width / height ratios, FP / FN) and per-part pixel counts."""
    pub, ours = replay.robot_mask(rep.published), replay.robot_mask(rep.ours)
    ious = replay.iou(pub, ours)
    keys = ("ours", "fp", "fp_edge", "fn", "fn_edge")
    parts = {n: dict.fromkeys(keys, 0) for n in rep.parts if n != "scene"}
    widths, heights = [], []
    for a, b, lab in zip(ours, pub, rep.labels, strict=True):
        fp, fn = a & ~b, b & ~a
        far_b = ndi.distance_transform_edt(~b) > EDGE_PX
        dist_a, (ri, ci) = ndi.distance_transform_edt(~a, return_indices=True)
        near = lab[ri, ci]  # the part of our nearest robot pixel
        for j, n in enumerate(rep.parts):
            if n in parts:
                mine, given = lab == j, near == j
                p = parts[n]
                p["ours"] += int((a & mine).sum())
                p["fp"] += int((fp & mine).sum())
                p["fp_edge"] += int((fp & mine & ~far_b).sum())
                p["fn"] += int((fn & given).sum())
                p["fn_edge"] += int((fn & given & (dist_a <= EDGE_PX)).sum())
        widths.append(_median_ratio(a.sum(1), b.sum(1)))
        heights.append(_median_ratio(a.sum(0), b.sum(0)))
    return {
        "frames": len(pub),
        "iou_median": float(np.median(ious)),
        "iou_p10": float(np.percentile(ious, 10)),
        "area_ratio": float(ours.sum() / max(pub.sum(), 1)),
        "row_width_ratio": float(np.nanmedian(widths)),
        "col_height_ratio": float(np.nanmedian(heights)),
        "fp": int((ours & ~pub).sum()),
        "fn": int((pub & ~ours).sum()),
        "parts": parts,
    }


def part_shifts(rep: PartReplay, reach: int = 5, min_px: int = 2000) -> dict[str, dict]:
    """Per part with >= min_px pixels: the share of its pixels inside the published mask as
    drawn and at the best shift (rows, cols; +down, +right) within +-reach pixels."""
    pub, ours = replay.robot_mask(rep.published), replay.robot_mask(rep.ours)
    out = {}
    for j, n in enumerate(rep.parts):
        part = ours & (rep.labels == j)
        if n == "scene" or part.sum() < min_px:
            continue
        shares = {
            (dy, dx): float((np.roll(part, (dy, dx), (1, 2)) & pub).sum() / part.sum())
            for dy in range(-reach, reach + 1)
            for dx in range(-reach, reach + 1)
        }
        best = max(shares, key=shares.get)
        out[n] = {"pixels": int(part.sum()), "inside": shares[(0, 0)], "shift": best,
                  "inside_shifted": shares[best]}  # fmt: skip
    return out


def format_diagnosis(name: str, d: dict, shifts: dict[str, dict]) -> str:
    lines = [
        f"{name}: {d['frames']} frames, robot IoU median {d['iou_median']:.3f} p10"
        f" {d['iou_p10']:.3f}; area ours/published {d['area_ratio']:.3f}; row width ratio"
        f" {d['row_width_ratio']:.3f}, column height ratio {d['col_height_ratio']:.3f};"
        f" FP {d['fp']} px, FN {d['fn']} px",
        f"{'part':<16}{'ours px':>9}{'FP':>7}{'FP edge':>9}{'FN':>7}{'FN edge':>9}"
        f"{'(FP-FN)/ours':>14}{'inside':>8}{'best shift':>12}{'inside':>8}",
    ]
    for n, p in d["parts"].items():
        if p["ours"] == 0 and p["fn"] == 0:
            continue
        s = shifts.get(n)
        tail = f"{s['inside']:>8.3f}{str(s['shift']):>12}{s['inside_shifted']:>8.3f}" if s else ""
        lines.append(
            f"{n:<16}{p['ours']:>9}{p['fp']:>7}{p['fp_edge']:>9}{p['fn']:>7}{p['fn_edge']:>9}"
            f"{(p['fp'] - p['fn']) / max(p['ours'], 1):>14.3f}{tail}"
        )
    return "\n".join(lines)


# Groups of ArmShape values searched together: name -> (field, indices; None = a scalar).
SHAPE_GROUPS = {
    "shoulder_radius": ("housing_radius", (0, 1)),
    "elbow_radius": ("housing_radius", (2,)),
    "wrist_radius": ("housing_radius", (3, 4, 5)),
    "shoulder_length": ("housing_length", (0, 1)),
    "elbow_length": ("housing_length", (2,)),
    "wrist_length": ("housing_length", (3, 4, 5)),
    "upper_arm_radius": ("upper_arm_radius", None),
    "forearm_radius": ("forearm_radius", None),
}
SEARCH_FACTORS = (0.85, 0.92, 1.08, 1.16)


def scale_group(shape: robot.ArmShape, group: str, factor: float) -> robot.ArmShape:
    """`shape` with SHAPE_GROUPS[group]'s values multiplied by `factor`."""
    field, idx = SHAPE_GROUPS[group]
    value = getattr(shape, field)
    if idx is None:
        return dataclasses.replace(shape, **{field: round(value * factor, 5)})
    new = tuple(round(v * factor, 5) if i in idx else v for i, v in enumerate(value))
    return dataclasses.replace(shape, **{field: new})


def search_shape(
    score: Callable[[robot.ArmShape], float],
    start: robot.ArmShape = robot.ARM_SHAPE,
    rounds: int = 2,
    log: Callable[[str], None] = print,
) -> tuple[robot.ArmShape, float]:
    """Coordinate search: each group in turn tries SEARCH_FACTORS, keeps the best if it beats
    the current score. Returns (shape, score)."""
    shape, best = start, score(start)
    log(f"start: {best:.4f}")
    for r in range(rounds):
        for group in SHAPE_GROUPS:
            trials = {k: score(scale_group(shape, group, k)) for k in SEARCH_FACTORS}
            k = max(trials, key=trials.get)
            if trials[k] > best + 1e-4:
                shape, best = scale_group(shape, group, k), trials[k]
            log(f"round {r} {group:<17}" + " ".join(f"x{k}: {v:.4f}" for k, v in trials.items())
                + f" -> {best:.4f}")  # fmt: skip
    return shape, best
