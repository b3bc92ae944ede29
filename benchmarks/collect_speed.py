"""Throughput of dataset collection: physics (MJX batches, C MuJoCo), rendering, a whole dataset.

python -m benchmarks.collect_speed [--mjx_batch_sizes=1,8] [--render_workers=0,1,2]
    [--dataset_episodes=100] [--dataset_runs=cold,warm] [--json_out=results.json]

Prints one table. Writes nothing unless --json_out is given (the dataset timing collects into
a temporary directory that is deleted afterwards). Timings are the best of --repeats runs
(render) or of one warm run after the compile (MJX); on a shared CPU they vary with its load.

The whole-dataset rows time ``python -m experiments.collect`` itself, in a fresh process each
(wall clock, interpreter start included): 'cold' with an empty JAX compilation cache, 'warm'
the same command again with the cache the cold run filled (what every later collection of the
same shapes on that machine costs), 'off' with the cache disabled.
"""

# isort: off
from envs import collect  # first: it picks the GL backend before anything imports mujoco

# isort: on
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from absl import app, flags

from dmbn_jax.io.atomic import write_json_atomic
from envs.render import RenderPool, RenderSettings
from envs.rollout import plan_episodes, rollout_c, rollout_mjx
from envs.scene import SceneConfig, build_scene
from experiments import entry, runtime_flags

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_MJX_BATCHES = runtime_flags.define_int_list(
    "mjx_batch_sizes", ["1", "8"], "MJX batch sizes ('' skips)"
)
_MJX_FRAMES = flags.DEFINE_integer("mjx_frames", 11, "frames per MJX episode (T-1)*substeps steps")
_C_EPISODES = flags.DEFINE_integer("c_episodes", 4, "full episodes for the C MuJoCo rate")
_SIZE = flags.DEFINE_integer("image_size", 128, "rendered image side (px)")
_WORKERS = runtime_flags.define_int_list("render_workers", ["0", "1", "2"], "render worker counts")
_RENDER_EPISODES = flags.DEFINE_integer("render_episodes", 4, "episodes (x T frames) per run")
_REPEATS = flags.DEFINE_integer("repeats", 3, "render runs per setting (best is reported)")
_DATASET = flags.DEFINE_integer("dataset_episodes", 100, "episodes of the dataset run (0 skips)")
_DATASET_PHYSICS = flags.DEFINE_enum("dataset_physics", "auto", ["auto", "mjx", "c"], "engine")
_DATASET_WORKERS = flags.DEFINE_integer("dataset_render_workers", 2, "render workers (dataset)")
_DATASET_BATCH = flags.DEFINE_integer("dataset_batch_size", 100, "physics batch (dataset runs)")
_DATASET_RUNS = flags.DEFINE_list(
    "dataset_runs",
    ["cold", "warm"],
    "dataset runs in order: cold, warm (cache of the runs so far), off",
)
_JSON = flags.DEFINE_string("json_out", "", "also write the rows as JSON here")


def _episodes(model, info, n: int, frames: int | None = None):
    """n alternating push/grasp specs, optionally cut to `frames` frames."""
    plan = collect.episode_plan(0, n, ("push", "grasp"))
    specs = plan_episodes(
        model, info, plan.actions, plan.thetas, "self", plan.object_xy, plan.timings
    )
    if frames is None:
        return specs
    steps = (frames - 1) * info.substeps
    return [dataclasses.replace(s, ctrl=s.ctrl[:steps], n_frames=frames) for s in specs]


def bench_mjx(model, info, batch: int, frames: int) -> list[dict]:
    specs = _episodes(model, info, batch, frames)
    steps = batch * (frames - 1) * info.substeps
    t0 = time.perf_counter()
    rollout_mjx(model, info, specs)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    rollout_mjx(model, info, specs)
    run = time.perf_counter() - t0
    return [
        row("MJX physics", f"B={batch}, {steps // batch} steps/ep", steps / run, "env-steps/s"),
        row("MJX compile (first call)", f"B={batch}", first - run, "s"),
    ]


def bench_c(model, info, n: int) -> dict:
    specs = _episodes(model, info, n)
    t0 = time.perf_counter()
    rollout_c(model, info, specs)
    run = time.perf_counter() - t0
    steps = sum(len(s.ctrl) for s in specs)
    return row("C MuJoCo physics", f"{n} episodes, serial", steps / run, "env-steps/s")


def bench_render(model, info, qpos: list[np.ndarray], size: int, workers: int, repeats: int):
    settings = RenderSettings(size, size)
    frames = sum(len(q) for q in qpos)
    best = np.inf
    with RenderPool(model, info.camera, settings, workers) as pool:
        pool.render(qpos[: max(workers, 1)])  # warm: contexts made, code paths touched
        for _ in range(repeats):
            t0 = time.perf_counter()
            pool.render(qpos)
            best = min(best, time.perf_counter() - t0)
    what = "serial (this process)" if workers == 0 else f"{workers} worker processes"
    return row(f"render {size}x{size}", what, frames / best, "frames/s")


def bench_dataset(n: int, physics: str, workers: int, batch: int, runs: list[str]) -> list[dict]:
    """Times the collect command in fresh processes; see the module doc for the run kinds."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cache = os.path.join(tmp, "jax_cache")
        for i, kind in enumerate(runs):
            if kind not in ("cold", "warm", "off"):
                raise app.UsageError(f"--dataset_runs: unknown run {kind!r} (cold, warm, off)")
            workdir = os.path.join(tmp, f"run{i}")
            cmd = [
                sys.executable, "-m", "experiments.collect", "--progress=false",
                f"--config={os.path.join(REPO, 'experiments', 'configs', 'collect.py')}",
                f"--workdir={workdir}", f"--compilation_cache_dir={'' if kind == 'off' else cache}",
                f"--config.num_episodes={n}", f"--config.physics={physics}",
                f"--config.render_workers={workers}", f"--config.batch_size={batch}",
            ]  # fmt: skip
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=REPO)
            total = time.perf_counter() - t0
            with open(os.path.join(workdir, collect.SUMMARY_FILE)) as f:
                summary = json.load(f)
            t = summary["timings"]
            label = f"{n} eps, {summary['physics']} B={batch}, {workers} render workers, {kind}"
            rows += [
                row("whole dataset (command)", label, total, "s"),
                row("  of which physics", "incl. planning and compile", t["physics_s"], "s"),
                row("  of which rendering", "", t["render_s"], "s"),
                row("  of which writing", "", t["write_s"], "s"),
            ]
    return rows


def row(what: str, setting: str, value: float, unit: str) -> dict:
    return {"what": what, "setting": setting, "value": float(value), "unit": unit}


def print_table(rows: list[dict]) -> None:
    print(f"{'what':<28}{'setting':<44}{'value':>12}  unit")
    for r in rows:
        print(f"{r['what']:<28}{r['setting']:<44}{r['value']:>12.1f}  {r['unit']}")


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    collect.check_image_size(_SIZE.value)
    workers = [int(w) for w in _WORKERS.value]
    batches = [int(b) for b in _MJX_BATCHES.value if b]
    if _MJX_FRAMES.value < 2 or any(b < 1 for b in batches) or any(w < 0 for w in workers):
        raise app.UsageError("need mjx_frames >= 2, batch sizes >= 1, render_workers >= 0")
    model, info = build_scene(SceneConfig(image_size=_SIZE.value))
    rows = [bench_c(model, info, _C_EPISODES.value)]
    qpos = list(rollout_c(model, info, _episodes(model, info, _RENDER_EPISODES.value))["qpos"])
    rows += [bench_render(model, info, qpos, _SIZE.value, w, _REPEATS.value) for w in workers]
    for b in batches:
        rows += bench_mjx(model, info, b, _MJX_FRAMES.value)
    if _DATASET.value > 0:
        rows += bench_dataset(
            _DATASET.value,
            _DATASET_PHYSICS.value,
            _DATASET_WORKERS.value,
            _DATASET_BATCH.value,
            _DATASET_RUNS.value,
        )
    print(f"cpu cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.1f}")
    print_table(rows)
    if _JSON.value:
        write_json_atomic(_JSON.value, rows)  # temp file + fsync + rename


if __name__ == "__main__":
    entry.run(main)
