"""Calibration of our scene to the published frames (robot base, camera, object, table, start
pose): the fit that ``python -m experiments.calibrate_camera`` runs and the table it prints.
The method's pieces are in envs/calibration.py."""

# isort: off
from envs import replay  # first: it picks the GL backend before anything imports mujoco

# isort: on
import dataclasses
import json
import math
import pathlib

import numpy as np
import scipy.optimize

from envs import calibration as cal
from envs import robot
from envs.scene import CALIBRATION_FILE, build_scene, lookat_xyaxes, scene_config


def demo_range(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    try:
        return list(range(int(lo), int(hi or lo) + 1))
    except ValueError as err:
        raise ValueError(f"demo range must look like 0-39, got {text!r}") from err


def object_points(folders, base: cal.BasePose):
    """Base-frame object positions [N, 3], mask centroids [N, 2] and masks of the frames where
    the object is fully visible."""
    pts, pix, masks = [], [], []
    for f in folders:
        m = cal.yellow_mask(f.images)
        c, n = cal.mask_centroids(m)
        vis = cal.fully_visible(n, f.images.shape[1])
        pts.append(base.to_base(f.object_pos[vis]))
        pix.append(c[vis])
        masks.append(m[vis])
    return np.concatenate(pts), np.concatenate(pix), np.concatenate(masks)


def initial_camera(points: np.ndarray, size: int) -> cal.Camera:
    """Behind and above the base, looking at the objects: the published frames' view."""
    target = np.median(points, axis=0)
    pos = np.array([0.0, target[1], 1.0])
    axes = lookat_xyaxes(pos, target)
    rot = np.stack([axes[:3], axes[3:], np.cross(axes[:3], axes[3:])], 1)
    return cal.Camera(pos, rot, 50.0, size)


def fit_camera_and_size(
    pts,
    pix,
    masks,
    borders,
    size,
    lift=0.0,
    fovy=None,
    cam=None,
    rounds=3,
    size0=(0.04, 0.04),
    n_points=None,
):
    """Alternates the camera fit (silhouette centroids + table edges) and the size fit;
    n_points: fit the camera on this many points (all by default)."""
    cam = cam or initial_camera(pts, size)
    rng = np.random.default_rng(0)
    sub = rng.choice(len(pts), min(600, len(pts)), replace=False)
    use = np.arange(len(pts)) if n_points is None else rng.choice(len(pts), n_points, False)
    r, h = size0
    for _ in range(rounds):
        lifted = pts + [0.0, 0.0, lift]
        table = (float(np.median(lifted[:, 2])) - h, borders)
        fit = cal.fit_camera(lifted[use], pix[use], size, cam, (r, h), table, fovy)
        cam = fit.camera
        r, h, stats = cal.fit_object_size(cam, lifted[sub], masks[sub])
    return fit, r, h, stats


@dataclasses.dataclass(frozen=True)
class TableProblem:
    """What the camera fit sees of the training folders: the base pose, the object's base-frame
    points, centroids and masks, the table's border pixels, the image size."""

    base: cal.BasePose
    points: np.ndarray
    pixels: np.ndarray
    masks: np.ndarray
    borders: dict
    size: int


def table_problem(folders) -> TableProblem:
    joints = np.concatenate([f.joint[:, :6] for f in folders])
    ends = np.concatenate([f.endpoint[:, :3] for f in folders])
    base = cal.fit_base_pose(joints, ends)
    pts, pix, masks = object_points(folders, base)
    table_frac = np.mean([cal.table_mask(f.images).mean(0) for f in folders], axis=0)
    size = folders[0].images.shape[1]
    return TableProblem(base, pts, pix, masks, cal.table_borders(table_frac > 0.3), size)


def table_camera(problem: TableProblem, lift: float = 0.0, fovy=None, init=None) -> dict:
    """Scene overrides (camera_pos / xyaxes / fovy, object radius / half height) of the camera
    fitted to the object's centroids and the table's edges alone (`fit_camera_and_size`), the
    object raised by `lift`; fovy: held at this value (None: fitted too), init: a start
    (cal.Camera). Adds the fit's median centroid and table residuals (px)."""
    p = problem
    fit, r, h, _ = fit_camera_and_size(
        p.points, p.pixels, p.masks, p.borders, p.size, lift, fovy, init, 3 if init is None else 2
    )
    cam = fit.camera
    return {
        "camera_pos": tuple(float(v) for v in cam.pos),
        "camera_xyaxes": tuple(float(v) for v in cam.xyaxes()),
        "camera_fovy": float(cam.fovy_deg),
        "object_radius": float(r),
        "object_half_height": float(h),
        "centroid_median_px": fit.median_px,
        "table_median_px": float(np.median(fit.table_residuals)),
        "camera": cam,
    }


def scene_from(base, cam, r, h, lift, resting_z, table, near, start, previous: dict) -> dict:
    """SceneConfig defaults: the world origin at the object's resting spot, our base yaw 0."""
    obj = base.to_base(np.zeros(3))  # the published world origin (the object's spot)
    centre_z = resting_z - float(base.pos[2]) + lift  # object centre in the base frame
    x_far, y_left, y_right = table
    top = centre_z - h
    return {
        **previous,
        "object_radius": round(r, 4),
        "object_half_height": round(h, 4),
        "table_extent": [
            round(near - obj[0], 4),  # the near edge (calibration.table_near)
            round(x_far - obj[0], 4),
            round(y_right - obj[1], 4),
            round(y_left - obj[1], 4),
        ],
        "self_base": [round(-obj[0], 5), round(-obj[1], 5), 0.0],
        "base_height": round(-top, 5),
        "start_pose": [round(float(v), 5) for v in start[:6]] + [0.0],  # the hand open
        "camera_pos": [round(float(v), 5) for v in cam.pos],
        "camera_xyaxes": [round(float(v), 6) for v in cam.xyaxes()],
        "camera_fovy": round(cam.fovy_deg, 3),
    }


def iou_objective(folders, base, previous_scene: dict, every: int = 4):
    """f(camera, lift, radius, half height) -> median robot IoU of our replay of `folders`
    (every ``every``-th row)."""

    def score(cam: cal.Camera, lift: float, r: float, h: float) -> float:
        overrides = {
            "camera_pos": tuple(cam.pos),
            "camera_xyaxes": tuple(cam.xyaxes()),
            "camera_fovy": cam.fovy_deg,
            "object_radius": r,
            "object_half_height": h,
        }
        scene = {**previous_scene, **overrides}
        cfg = scene_config("default", **{k: scene[k] for k in overrides}, image_size=cam.size)
        model, info = build_scene(cfg)
        pairs = replay.render_replay(model, info, base, lift, folders, every)
        return float(
            np.median(
                np.concatenate(
                    [replay.iou(replay.robot_mask(p), replay.robot_mask(o)) for p, o in pairs]
                )
            )
        )

    return score


COLOUR_FIELDS = ("object_rgba", "table_rgba")


def match_colours(folders, base, lift, scene: dict, rounds: int = 2) -> tuple[dict, dict]:
    """Object and table colours (rgba) whose rendered medians match the published frames':
    each round scales every channel by published median / ours (the replayed states, the
    object's and the table's pixels by their masks). Returns (new colours, medians)."""
    scene = dict(scene)
    fields = {k: v for k, v in scene.items() if k not in ("ambient", "headlight", "key_light")}
    for _ in range(rounds):
        model, info = build_scene(scene_config("default", **fields))
        pairs = replay.render_replay(model, info, base, lift, folders, 3)
        pub = np.concatenate([p for p, _ in pairs])
        ours = np.concatenate([o for _, o in pairs])
        medians = {}
        for field, mask in (("object_rgba", cal.yellow_mask), ("table_rgba", cal.table_mask)):
            both = mask(pub) & mask(ours)
            m_pub, m_our = np.median(pub[both], 0), np.median(ours[both], 0)
            rgb = np.clip(np.asarray(fields[field][:3]) * m_pub / np.maximum(m_our, 1), 0, 1)
            fields[field] = [round(float(v), 4) for v in rgb] + [1.0]
            medians[field] = {"published": m_pub.tolist(), "ours_before": m_our.tolist()}
    return {k: fields[k] for k in COLOUR_FIELDS}, medians


def calibrate(
    src: pathlib.Path,
    train_demos: str = "0-39",
    held_out_demos: str = "40-49",
    previous_file: pathlib.Path = CALIBRATION_FILE,
    refine: bool = True,
    iou_folders: int = 12,
    iou_every: int = 4,
) -> dict:
    """The calibration record ({'scene', 'published', 'fit'}) fitted on the published data at
    ``src``: fitted on ``train_demos``, checked on ``held_out_demos`` (a-b ranges); the fields
    not measured (idle pose, lighting) come from ``previous_file``. ``refine``: pick fovy and
    the object's lift by the robot-silhouette IoU of ``iou_folders`` training folders (every
    ``iou_every``-th row)."""
    train, held = demo_range(train_demos), demo_range(held_out_demos)
    folders = list(cal.read_folders(src, demos=set(train)))
    held_folders = list(cal.read_folders(src, demos=set(held)))
    size = folders[0].images.shape[1]
    joints = np.concatenate([f.joint[:, :6] for f in folders])
    ends = np.concatenate([f.endpoint[:, :3] for f in folders])
    base = cal.fit_base_pose(joints, ends)
    ur10 = ur10_residual(joints, ends)
    start = cal.start_pose(
        np.stack([f.joint[0] for f in folders]), np.stack([f.joint[1] for f in folders])
    )
    pts, pix, masks = object_points(folders, base)
    table_frac = np.mean([cal.table_mask(f.images).mean(0) for f in folders], axis=0)
    borders = cal.table_borders(table_frac > 0.3)
    fit, r, h, size_stats = fit_camera_and_size(pts, pix, masks, borders, size)
    lift, iou_best, table_fovy = 0.0, float("nan"), fit.camera.fovy_deg
    # the fields this command does not measure (idle pose, lighting) come from the file it
    # replaces, else from the scene defaults in the repository
    previous = json.loads(pathlib.Path(previous_file).read_text())
    resting_z = float(np.median([f.object_pos[0, 2] for f in folders]))
    if refine:
        pick = folders[:: max(1, len(folders) // iou_folders)][:iou_folders]
        score = iou_objective(pick, base, previous["scene"], iou_every)

        def negative(p):
            f, *_ = fit_camera_and_size(
                pts, pix, masks, borders, size, p[1], p[0], fit.camera, 1, (r, h), 400
            )
            value = score(f.camera, p[1], r, h)
            print(f"  fovy {p[0]:6.2f} deg, lift {p[1]:+.4f} m: robot IoU {value:.4f}", flush=True)
            return -value

        best = scipy.optimize.minimize(
            negative,
            [table_fovy, 0.02],
            method="Nelder-Mead",
            options={
                "initial_simplex": [[table_fovy, 0.0], [table_fovy + 6, 0.0], [table_fovy, 0.05]],
                "xatol": 0.3,
                "fatol": 1e-3,
                "maxfev": 40,
            },
        )
        fovy, lift = float(best.x[0]), float(best.x[1])
        fit, r, h, size_stats = fit_camera_and_size(
            pts, pix, masks, borders, size, lift, fovy, fit.camera, 2, (r, h)
        )
        iou_best = -float(best.fun)
    cam = fit.camera
    h_pts, h_pix, _ = object_points(held_folders, base)
    held_err = np.linalg.norm(
        cal.silhouette_centroids(cam, h_pts + [0.0, 0.0, lift], r, h) - h_pix, axis=1
    )
    near = cal.table_near(cam, resting_z - float(base.pos[2]) + lift - h, table_frac > 0.3)
    scene = scene_from(base, cam, r, h, lift, resting_z, fit.table, near, start, previous["scene"])
    colours, colour_stats = match_colours(folders[::8], base, lift, scene)
    scene.update(colours)
    record = {
        "scene": scene,
        "published": {
            "base_pos": [round(float(v), 6) for v in base.pos],
            "base_yaw": round(base.yaw, 6),
            "tool": round(base.tool, 5),
            "object_lift": round(lift, 4),
            "object_resting_z": round(resting_z, 5),
            "hand_closed": replay.PUBLISHED_HAND_CLOSED,
        },
        "fit": {
            "command": "python -m experiments.calibrate_camera --src=<data2020> --overwrite",
            "train_demos": train_demos,
            "held_out_demos": held_out_demos,
            "base_rms_mm": round(1000 * base.rms, 3),
            "base_max_mm": round(1000 * base.max, 3),
            "base_rows": base.rows,
            "ur10_rms_mm": round(1000 * ur10, 2),
            "object_points": int(len(pts)),
            "reprojection_median_px": round(fit.median_px, 3),
            "reprojection_p90_px": round(fit.p90_px, 3),
            "held_out_points": int(len(h_pts)),
            "held_out_median_px": round(float(np.median(held_err)), 3),
            "held_out_p90_px": round(float(np.percentile(held_err, 90)), 3),
            "table_median_px": round(float(np.median(fit.table_residuals)), 3),
            "table_fovy_deg": round(table_fovy, 3),
            "iou_refined": round(iou_best, 4),
            "size": {k: round(v, 4) for k, v in size_stats.items()},
            "colours": colour_stats,
        },
    }
    return record


def ur10_residual(joints: np.ndarray, ends: np.ndarray) -> float:
    """RMS endpoint residual (m) of the same fit with UR10 DH lengths instead (a check)."""
    return cal.fit_base_pose(joints, ends, (robot.UR10_D, robot.UR10_A)).rms


def format_record(record: dict, seconds: float) -> str:
    f, s, p = record["fit"], record["scene"], record["published"]
    xyz = lambda v: "(" + ", ".join(f"{x:.4f}" for x in v) + ")"  # noqa: E731
    rows = [
        ("base pose: endpoint RMS / max (UR5 DH)",
         f"{f['base_rms_mm']:.2f} / {f['base_max_mm']:.2f} mm over {f['base_rows']} rows"),
        ("base pose: endpoint RMS (UR10 DH, check)", f"{f['ur10_rms_mm']:.1f} mm"),
        ("base in the published world",
         f"{xyz(p['base_pos'])} yaw {math.degrees(p['base_yaw']):.2f} deg"),
        ("object centroid: median / p90, train",
         f"{f['reprojection_median_px']:.3f} / {f['reprojection_p90_px']:.3f} px,"
         f" {f['object_points']} frames (target median <= 2)"),
        ("object centroid: median / p90, held out",
         f"{f['held_out_median_px']:.3f} / {f['held_out_p90_px']:.3f} px,"
         f" {f['held_out_points']} frames"),
        ("table edges: median residual",
         f"{f['table_median_px']:.3f} px (fovy from the table alone {f['table_fovy_deg']:.2f})"),
        ("camera (base frame)", f"{xyz(s['camera_pos'])} fovy {s['camera_fovy']:.2f} deg"),
        ("object: radius / half height / lift",
         f"{s['object_radius']:.4f} / {s['object_half_height']:.4f} / {p['object_lift']:.4f} m"),
        ("object: area model / published",
         f"{f['size']['model_area_px']:.0f} / {f['size']['area_px']:.0f} px"),
        ("robot IoU at the picked fovy / lift", f"{f['iou_refined']:.3f}"),
    ]  # fmt: skip
    width = max(len(r[0]) for r in rows)
    lines = [f"{'quantity':<{width}}  value", "-" * (width + 40)]
    lines += [f"{k:<{width}}  {v}" for k, v in rows]
    lines.append(f"({seconds:.0f} s)")
    return "\n".join(lines)
