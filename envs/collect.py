"""Collecting a push/grasp dataset: plan -> physics (MJX batches or C MuJoCo) -> render -> write.

Workdir layout::

    <workdir>/dataset/           # dmbn_jax.data dataset (DatasetWriter / load_dataset)
    <workdir>/summary.json       # effect statistics, split counts, timings
    <workdir>/contact_sheet.png  # first push and grasp, several views (config.contact_sheet)
    <workdir>/variants.png       # every scene variant (config.variant_sheet)

Determinism: episode i's action is actions[i % len(actions)] and its direction theta is drawn
from a generator seeded by (seed, i), so the first k episodes do not depend on num_episodes.
Physics runs in fixed batches [j * B, (j + 1) * B) (the last one padded by repeating its last
episode, so MJX compiles once), and a resumed collection recomputes the whole batch it restarts
in: an interrupted and resumed run simulates exactly the batches of a straight run, hence
writes the same bytes. Extending a finished dataset (resume with a larger num_episodes) changes
the padding of its last batch: C MuJoCo episodes are independent, MJX ones are vmapped and so
element-wise independent in principle, but bit-identity is only guaranteed for C physics.
Everything that shapes the data (scene, engine, batch size, render settings, seed) is recorded
in the dataset's metadata; DatasetWriter refuses to resume with different values.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib
import time
import uuid
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

# isort: off
from envs.render import RenderPool, RenderSettings  # first: it picks the GL backend for mujoco

# isort: on
import jax
import ml_collections
import numpy as np

from dmbn_jax.data import (
    DatasetWriter,
    Episode,
    load_dataset,
    make_splits,
    reference_paths,
)
from dmbn_jax.io import locks
from dmbn_jax.io.atomic import clean_leftovers
from dmbn_jax.io.progress import bar as progress_bar
from envs import calibration
from envs.actions import (
    ACTIONS,
    AGENTS,
    LIFT_HEIGHT,
    PUSH_DISTANCE,
    Timing,
    sample_thetas,
    sample_timing,
)
from envs.contact_sheet import comparison_sheet, episode_sheet, save_png, variant_sheet
from envs.rollout import agent_clearance, plan_episodes, rollout_c, rollout_mjx
from envs.scene import VARIANTS, SceneConfig, build_scene, config_from_mapping, scene_xml

IMAGE_SIZE_MULTIPLE = 64  # the DMBN image encoder halves the size in 6 conv + maxpool stages
PHYSICS = ("auto", "mjx", "c")
DATASET_DIR = "dataset"
SUMMARY_FILE = "summary.json"
CONTACT_SHEET_FILE = "contact_sheet.png"
VARIANT_SHEET_FILE = "variants.png"
SOURCE = "dmbn-jax simulated push/grasp (envs.collect)"
SHEET_CELL = 128  # contact sheet frames (px), whatever the dataset's image size
LIFTING_ACTIONS = ("grasp",)  # actions whose success is a lift; the others move the object
ON_TABLE_TOLERANCE = 0.02  # m: a pushed object's centre stays this close to its start height
HIDDEN_PIXELS = 5  # a frame with fewer object pixels (at 128 x 128) hides the object


def check_image_size(size: int) -> int:
    """Returns `size` if the DMBN image encoder can take size x size images, else ValueError.

    Its 6 conv + 2x2 max-pool stages need a positive multiple of 2**6 = 64 (64, 128, 192, ...).
    """
    if isinstance(size, bool) or not isinstance(size, int | np.integer):
        raise ValueError(f"image size must be an integer, got {size!r}")
    if size <= 0 or size % IMAGE_SIZE_MULTIPLE:
        raise ValueError(
            f"image size {size} is not a positive multiple of {IMAGE_SIZE_MULTIPLE}: the DMBN "
            "image encoder halves it in 6 conv + max-pool stages (use 64, 128, 192, ...)"
        )
    return int(size)


def resolve_physics(name: str) -> str:
    """'auto' -> 'mjx' when JAX has an accelerator, else 'c' (C MuJoCo is far faster on CPU)."""
    if name not in PHYSICS:
        raise ValueError(f"unknown physics {name!r}; expected one of {PHYSICS}")
    if name != "auto":
        return name
    return "c" if jax.default_backend() == "cpu" else "mjx"


def _positive_int(config: ml_collections.ConfigDict, name: str, minimum: int = 1) -> int:
    value = config[name]
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"config.{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def scene_of(config: ml_collections.ConfigDict) -> SceneConfig:
    """The scene: preset config.variant, config.scene's non-None overrides, config.image_size."""
    if config.variant not in VARIANTS:
        raise ValueError(f"unknown variant {config.variant!r}; expected one of {VARIANTS}")
    return config_from_mapping(
        config.variant, config.get("scene", {}), image_size=int(config.image_size)
    )


def validate_config(config: ml_collections.ConfigDict) -> None:
    """Raises ValueError naming the first bad field; nothing is built or written."""
    _positive_int(config, "num_episodes")
    _positive_int(config, "batch_size")
    _positive_int(config, "render_workers", minimum=0)
    check_image_size(config.image_size)
    scene = scene_of(config)
    actions = tuple(config.actions)
    if not actions:
        raise ValueError("config.actions is empty")
    for action in actions:
        if action not in ACTIONS:
            raise ValueError(f"unknown action {action!r}; expected one of {ACTIONS}")
    if config.agent not in AGENTS:
        raise ValueError(f"unknown agent {config.agent!r}; expected one of {AGENTS}")
    if config.agent == "other" and not scene.has_other:
        raise ValueError(f"variant {config.variant!r} has no other agent to act")
    if config.agent == "self" and scene.has_other:
        raise ValueError(
            f"variant {config.variant!r} has another agent: our robot waits there, "
            "set config.agent='other'"
        )
    if not 0 <= config.object_spread <= 0.1:
        raise ValueError(f"config.object_spread must be in [0, 0.1] m, got {config.object_spread}")
    if config.physics not in PHYSICS:
        raise ValueError(f"unknown physics {config.physics!r}; expected one of {PHYSICS}")
    for name in ("shadow_size", "multisamples"):
        if config[name] < -1:
            raise ValueError(f"config.{name} must be -1 (scene's value) or >= 0")
    make_splits(0, dict(config.splits), int(config.split_seed))  # checks the fractions
    if config.get("joint_source", "measured") not in JOINT_SOURCES:
        raise ValueError(
            f"config.joint_source must be one of {JOINT_SOURCES}, got {config.joint_source!r}"
        )
    if not config.success_tolerance > 0:
        raise ValueError(f"config.success_tolerance must be > 0, got {config.success_tolerance}")


def empty_splits(config: ml_collections.ConfigDict) -> tuple[list[str], int | None]:
    """(splits with a positive fraction that config.num_episodes leaves without an episode,
    the smallest num_episodes that fills every split, None if none up to 100x as many).
    Splits are drawn per action (stratified), as the writer draws them."""
    fractions, actions = dict(config.splits), tuple(config.actions)

    def empty(n: int) -> list[str]:
        labels = [actions[i % len(actions)] for i in range(n)]
        splits = make_splits(n, fractions, int(config.split_seed), stratify_by=labels)
        return [name for name, f in fractions.items() if float(f) > 0 and not splits[name]]

    n = int(config.num_episodes)
    missing = empty(n)
    if not missing:
        return [], n
    enough = next((m for m in range(n + 1, 100 * n + 2) if not empty(m)), None)
    return missing, enough


def empty_split_message(config: ml_collections.ConfigDict) -> str | None:
    """What is wrong when a split would be empty (see `empty_splits`), else None."""
    missing, enough = empty_splits(config)
    if not missing:
        return None
    fix = f"{enough} episodes would fill every split" if enough else "add episodes"
    return (
        f"config.splits {dict(config.splits)} leave split(s) {missing} empty with "
        f"{config.num_episodes} episodes ({len(config.actions)} actions, split per action); "
        f"{fix}, or set those fractions to 0"
    )


def check_workdir(workdir: str | os.PathLike, resume: bool, overwrite: bool) -> pathlib.Path:
    """The workdir path; FileExistsError if it holds anything and neither flag is given."""
    if resume and overwrite:
        raise ValueError("pass resume or overwrite, not both")
    path = pathlib.Path(workdir)
    if path.exists() and not path.is_dir():
        raise FileExistsError(f"{path}: exists and is not a directory")
    if path.is_dir() and any(path.iterdir()) and not (resume or overwrite):
        raise FileExistsError(
            f"{path}: already exists and is not empty; pass --resume to continue the collection "
            "in it or --overwrite to replace it"
        )
    return path


def render_settings(config: ml_collections.ConfigDict) -> RenderSettings:
    keep = lambda v: None if v < 0 else int(v)
    size = int(config.image_size)
    return RenderSettings(size, size, keep(config.shadow_size), keep(config.multisamples))


@dataclasses.dataclass(frozen=True)
class EpisodePlan:
    """Per episode i: actions[i], thetas[i] (agent frame), object_xy[i] (m, the object's start
    offset from the table spot) and timings[i] (speeds)."""

    actions: list[str]
    thetas: np.ndarray
    object_xy: np.ndarray
    timings: list[Timing]


def episode_plan(
    seed: int,
    num_episodes: int,
    actions: Sequence[str],
    object_spread: float = 0.0,
    vary_timing: bool = True,
) -> EpisodePlan:
    """Episode i does actions[i % len]; its theta, then its object offset (uniform in a disc of
    radius object_spread) and its timing (actions.sample_timing) come from a generator seeded by
    (seed, i) only."""
    names = [actions[i % len(actions)] for i in range(num_episodes)]
    thetas, xy, timings = [], [], []
    for i, a in enumerate(names):
        rng = np.random.default_rng([seed, i])
        thetas.append(sample_thetas(rng, 1, a)[0])
        r, phi = object_spread * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        xy.append((r * np.cos(phi), r * np.sin(phi)))
        timings.append(sample_timing(rng) if vary_timing else Timing())
    return EpisodePlan(names, np.array(thetas), np.array(xy).reshape(-1, 2), timings)


# The 'joint' modality: the measured joint angles ('measured', as the published data), or the
# servo references that produced them ('reference': what executing a trajectory needs; the
# measured angles lag the references and a closed hand's stop at the object).
JOINT_SOURCES = {"measured": "joint", "reference": "joint_ref"}
MOVED = 0.003  # m: the object has moved (the published episodes' contact frame, same rule)


def effect_stats(object_pos: np.ndarray) -> dict[str, float]:
    """object_pos [T, 3] -> horizontal travel and final rise of the object (m), and the first
    frame where it is MOVED from its start (-1 if never)."""
    start, end = object_pos[0].astype(np.float64), object_pos[-1].astype(np.float64)
    moved = np.linalg.norm(object_pos - object_pos[0], axis=1) > MOVED
    return {
        "push_distance": float(np.linalg.norm(end[:2] - start[:2])),
        "lift_height": float(end[2] - start[2]),
        "max_lift_height": float(object_pos[:, 2].max() - start[2]),
        "moved_step": int(np.argmax(moved)) if moved.any() else -1,
    }


def _scene_record(config, physics: str, model, info, settings: RenderSettings) -> dict[str, Any]:
    """What must match to resume: everything that shapes the bytes of an episode."""
    xml = scene_xml(info.config)
    return {
        "variant": config.variant,
        "agent": config.agent,
        "actions": list(config.actions),
        "image_size": int(config.image_size),
        "camera": info.camera,
        "physics": physics,
        "batch_size": int(config.batch_size) if physics == "mjx" else None,
        "shadow_size": int(
            model.vis.quality.shadowsize if settings.shadow_size is None else settings.shadow_size
        ),
        "multisamples": int(
            model.vis.quality.offsamples if settings.multisamples is None else settings.multisamples
        ),
        "scene_config": dataclasses.asdict(info.config),
        "scene_xml_sha256": hashlib.sha256(xml.encode()).hexdigest(),
        "record_dt": float(info.record_dt),
        "theta_rule": "sample_thetas(np.random.default_rng([seed, i]), 1, action)",
        "object_spread": float(config.object_spread),
        "vary_timing": bool(config.vary_timing),
        # only when not the default, so collections made before the option still resume
        **(
            {"joint_source": source}
            if (source := config.get("joint_source", "measured")) != "measured"
            else {}
        ),
    }


def _rollout(
    model, info, physics: str, plan: EpisodePlan, ids: list[int], agent: str, batch_size: int
) -> dict[str, np.ndarray]:
    """Physics for episodes `ids`; MJX batches are padded to batch_size (one compiled shape)."""
    n = len(ids)
    if physics == "mjx" and n < batch_size:
        ids = ids + [ids[-1]] * (batch_size - n)
    specs = plan_episodes(
        model,
        info,
        [plan.actions[i] for i in ids],
        plan.thetas[ids],
        agent,
        plan.object_xy[ids],
        [plan.timings[i] for i in ids],
    )
    traj = (rollout_mjx if physics == "mjx" else rollout_c)(model, info, specs)
    return {k: (v[:n] if k != "time" else v) for k, v in traj.items()}


_EXTRAS = (
    "object_pos",
    "object_quat",
    "ee_pose",
    "qpos",
    "joint_ref",
    "contact",
    "other_joint",
    "other_ee_pose",
)


def make_episode(
    traj: Mapping[str, np.ndarray],
    b: int,
    frames: np.ndarray,
    action: str,
    theta: float,
    index: int,
    agent: str,
    extra_info: Mapping[str, Any] | None = None,
    joint_source: str = "measured",
) -> Episode:
    """Episode b of a rollout batch (its first length[b] frames) with its rendered frames
    [T, H, W, 3]; its 'joint' modality from JOINT_SOURCES[joint_source]."""
    t = int(traj["length"][b])
    joint = np.asarray(traj[JOINT_SOURCES[joint_source]][b, :t], np.float32)
    arrays = {"image": frames[:t], "joint": joint}
    arrays.update({k: np.asarray(traj[k][b, :t]) for k in _EXTRAS if k in traj})
    info = {
        "index": index,
        "agent": agent,
        "touch_step": int(traj["touch_step"][b]),
        **effect_stats(traj["object_pos"][b, :t]),
        **(extra_info or {}),
    }
    return Episode(arrays, action, float(theta), info)


def object_visibility(frames: np.ndarray, rgba) -> dict[str, float]:
    """Object pixels per frame (median over frames where visible) and the frames that hide it,
    for uint8 frames [T, H, W, 3]; thresholds scale with the image area (128 x 128 reference)."""
    counts = calibration.object_mask(frames, rgba).sum(axis=(1, 2))
    scale = frames.shape[1] * frames.shape[2] / 128**2
    hidden = counts < HIDDEN_PIXELS * scale
    visible = counts[~hidden]
    return {
        "object_pixels": float(np.median(visible) / scale) if visible.size else 0.0,
        "object_hidden_frames": int(hidden.sum()),
    }


def episode_success(action: str, stats: Mapping[str, float], tolerance: float) -> bool:
    """Whether the object did what the action aims at, within `tolerance` metres.

    Lifting actions: risen LIFT_HEIGHT and stayed above its start spot. The others: moved
    PUSH_DISTANCE along the table and stayed on it.
    """
    travel, lift = stats["push_distance"], stats["lift_height"]
    if action in LIFTING_ACTIONS:
        return abs(lift - LIFT_HEIGHT) <= tolerance and travel <= tolerance
    return abs(travel - PUSH_DISTANCE) <= tolerance and abs(lift) <= ON_TABLE_TOLERANCE


def summarize_collection(ds, config: ml_collections.ConfigDict) -> dict[str, Any]:
    """Per action: count, lengths, travel / lift statistics and successes; split counts."""
    infos, actions = ds.infos, np.array(ds.actions)
    per_action = {}
    for action in sorted(set(ds.actions)):
        idx = np.flatnonzero(actions == action)
        dist = np.array([infos[i]["push_distance"] for i in idx])
        lift = np.array([infos[i]["lift_height"] for i in idx])
        touched = np.array([infos[i]["touch_step"] >= 0 for i in idx])
        touch = np.array([infos[i].get("moved_step", infos[i]["touch_step"]) for i in idx])
        success = [episode_success(action, infos[i], config.success_tolerance) for i in idx]
        hidden = sum(infos[i].get("object_hidden_frames", 0) for i in idx)
        clearance = [
            infos[i]["min_agent_distance"] for i in idx if "min_agent_distance" in infos[i]
        ]
        per_action[action] = {
            "episodes": int(idx.size),
            "length": [
                int(ds.lengths[idx].min()),
                float(ds.lengths[idx].mean()),
                int(ds.lengths[idx].max()),
            ],
            "push_distance": [float(dist.min()), float(dist.mean()), float(dist.max())],
            "lift_height": [float(lift.min()), float(lift.mean()), float(lift.max())],
            "moved_step": [int(touch.min()), float(touch.mean()), int(touch.max())],
            "touched": int(touched.sum()),
            "success": int(np.sum(success)),
            "object_hidden_fraction": float(hidden / max(int(ds.lengths[idx].sum()), 1)),
            "object_pixels_median": float(
                np.median([infos[i].get("object_pixels", 0.0) for i in idx])
            ),
        }
        if clearance:
            per_action[action]["min_agent_distance"] = float(np.min(clearance))
    splits = {
        name: {a: int(np.sum(actions[ids] == a)) for a in per_action}
        for name, ids in ds.splits.items()
    }
    return {
        "episodes": ds.num_episodes,
        "per_action": per_action,
        "splits": splits,
        "success_tolerance": float(config.success_tolerance),
    }


def format_collection(summary: Mapping[str, Any]) -> str:
    """Plain-text table of summarize_collection's output."""
    head = (
        f"{'action':<8}{'eps':>5}{'T min/mean/max':>16}{'moved min/mean/max':>20}"
        f"{'travel m min/mean/max':>23}{'lift m min/mean/max':>22}{'success':>9}"
        f"{'hidden':>8}{'obj px':>8}{'clear mm':>10}"
    )
    lines = [head]
    fmt3 = lambda v, p: "/".join(f"{x:.{p}f}" for x in v)
    for action, r in summary["per_action"].items():
        clear = r.get("min_agent_distance")
        lines.append(
            f"{action:<8}{r['episodes']:>5}{fmt3(r['length'], 0):>16}"
            f"{fmt3(r['moved_step'], 0):>20}{fmt3(r['push_distance'], 3):>23}"
            f"{fmt3(r['lift_height'], 3):>22}{r['success']:>5}/{r['episodes']:<3}"
            f"{100 * r['object_hidden_fraction']:>7.1f}%{r['object_pixels_median']:>8.0f}"
            + (f"{1000 * clear:>10.1f}" if clear is not None else f"{'-':>10}")
        )
    lines.append(f"{'split':<8}" + "".join(f"{a:>8}" for a in summary["per_action"]))
    for name, counts in summary["splits"].items():
        lines.append(f"{name:<8}" + "".join(f"{n:>8}" for n in counts.values()))
    return "\n".join(lines)


def _write_json_atomic(path: pathlib.Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        tmp.write_text(json.dumps(obj, indent=1, allow_nan=False))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _contact_sheet(model, info, ds, settings, path: pathlib.Path, reference_src: str) -> None:
    """First episode of each action: beside the published episode closest in direction (when
    the published data is found), then from the free views."""
    picks = []
    for action in dict.fromkeys(ds.actions):  # first episode of each action
        i = ds.actions.index(action)
        picks.append((f"#{i} {action}", np.asarray(ds.episode(i).arrays["qpos"]), ds.thetas[i]))
    title = (
        f"{ds.path.parent.name}/{ds.path.name}: {ds.num_episodes} episodes, "
        f"{info.config.variant} scene"
    )
    parts = []
    src = None  # the comparison rows need the published data; skipped when it is not found
    if reference_src or reference_paths.reference_found():
        src = reference_paths.find_reference_src(reference_src, given_as="config.reference_src")
    if src is not None:
        firsts = [ds.actions.index(a) for a in dict.fromkeys(ds.actions)]
        ours = [
            (label, ds.episode(i).arrays["image"], theta)
            for i, (label, _, theta) in zip(firsts, picks, strict=True)
        ]
        parts.append(comparison_sheet(src, ours, cell=SHEET_CELL))
    parts.append(
        episode_sheet(
            model,
            info.camera,
            info.table_z,
            [(label, qpos) for label, qpos, _ in picks],
            cell=SHEET_CELL,
            settings=settings,
            title=title,
        )
    )
    width = max(p.shape[1] for p in parts)
    pad = lambda p: np.pad(p, ((0, 0), (0, width - p.shape[1]), (0, 0)), constant_values=255)
    save_png(np.concatenate([pad(p) for p in parts]), path)


def collect_dataset(
    config: ml_collections.ConfigDict,
    workdir: str | os.PathLike,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    callback: Callable[[int, Episode], None] | None = None,
) -> dict[str, Any]:
    """Collects config.num_episodes episodes into <workdir>/dataset; returns the summary.

    resume: keep the episodes already on disk and continue (also extends a finished dataset to
    a larger num_episodes). overwrite: replace an existing workdir's dataset (the old one is
    removed only once the new one is complete). callback(i, episode) runs after each write.
    Raises ValueError / FileExistsError for bad config or workdir before any work. The workdir
    is locked throughout (a second collection into it fails at once: WorkdirInUseError), and
    what a killed collection left aside is tidied first (the dataset's staging: its writer).
    """
    validate_config(config)
    with locks.locked(workdir, "workdir"):
        clean_leftovers(pathlib.Path(workdir) / SUMMARY_FILE, "summary")
        return _collect(config, workdir, resume, overwrite, progress, callback)


def _collect(config, workdir, resume, overwrite, progress, callback) -> dict[str, Any]:
    workdir = check_workdir(workdir, resume, overwrite)
    problem = empty_split_message(config)
    if problem:
        warnings.warn(problem, stacklevel=3)  # the caller of collect_dataset
    t_start = time.perf_counter()
    physics = resolve_physics(config.physics)
    settings = render_settings(config)
    model, info = build_scene(scene_of(config))
    n, batch = int(config.num_episodes), int(config.batch_size)
    plan = episode_plan(
        int(config.seed),
        n,
        tuple(config.actions),
        float(config.object_spread),
        bool(config.vary_timing),
    )
    timings = {"physics_s": 0.0, "render_s": 0.0, "write_s": 0.0}
    workdir.mkdir(parents=True, exist_ok=True)
    with DatasetWriter(
        workdir / DATASET_DIR,
        SOURCE,
        seed=int(config.seed),
        scene=_scene_record(config, physics, model, info, settings),
        overwrite=overwrite,
        resume=resume,
    ) as writer:
        start = writer.num_existing
        if start > n:
            raise ValueError(
                f"{workdir / DATASET_DIR} already has {start} episodes, more than "
                f"config.num_episodes={n}"
            )
        writer.set_splits(seed=int(config.split_seed), fractions=dict(config.splits))
        shown = progress_bar(n, start, desc="collect", unit="episode", disable=not progress)
        with RenderPool(model, info.camera, settings, int(config.render_workers)) as pool:
            for b0 in range((start // batch) * batch, n, batch):
                ids = list(range(b0, min(b0 + batch, n)))
                t0 = time.perf_counter()
                traj = _rollout(model, info, physics, plan, ids, config.agent, batch)
                t1 = time.perf_counter()
                new = [i for i in ids if i >= start]  # the batch's earlier ones are on disk
                qpos = [traj["qpos"][i - b0, : traj["length"][i - b0]] for i in new]
                frames = pool.render(qpos)
                t2 = time.perf_counter()
                for i, q, f in zip(new, qpos, frames, strict=True):
                    extra = object_visibility(f, info.config.object_rgba)
                    if info.has_other:
                        extra["min_agent_distance"] = agent_clearance(model, info, q)
                    ep = make_episode(
                        traj, i - b0, f, plan.actions[i], plan.thetas[i], i, config.agent, extra,
                        str(config.get("joint_source", "measured")),
                    )  # fmt: skip
                    writer.add(ep)
                    if callback is not None:
                        callback(i, ep)
                    if shown is not None:
                        shown.update(1)
                timings["physics_s"] += t1 - t0
                timings["render_s"] += t2 - t1
                timings["write_s"] += time.perf_counter() - t2
        if shown is not None:
            shown.close()
    ds = load_dataset(workdir / DATASET_DIR)
    summary = summarize_collection(ds, config)
    summary.update(physics=physics, new_episodes=n - start, timings=timings)
    if config.contact_sheet:
        _contact_sheet(
            model, info, ds, settings, workdir / CONTACT_SHEET_FILE, config.reference_src
        )
    elif overwrite:
        (workdir / CONTACT_SHEET_FILE).unlink(missing_ok=True)  # it showed the old dataset
    if config.variant_sheet:
        save_png(variant_sheet(cell=SHEET_CELL, settings=settings), workdir / VARIANT_SHEET_FILE)
    elif overwrite:
        (workdir / VARIANT_SHEET_FILE).unlink(missing_ok=True)
    summary["timings"]["total_s"] = time.perf_counter() - t_start
    _write_json_atomic(workdir / SUMMARY_FILE, summary)
    return summary
