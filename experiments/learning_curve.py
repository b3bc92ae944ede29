"""Learning curve of a DMBN config: validation errors against training time, beside retrieval.

python -m experiments.learning_curve --config=experiments/configs/quickstart.py \
    --workdir=runs/curve [--sources=simulate,reference] [--points=8] [--cores=2]

Trains the config once per data source (``--sources``: values of config.data.source, comma
separated; default the config's own) in <workdir>/<source>/ and, at every evaluation, scores the
current parameters with experiments.train's final protocol (one image, or everything, observed
just before contact -> the whole validation trajectory) beside pixel-NN and latent-NN
retrieval (dmbn_jax/analysis/learning_curve.py). Writes <workdir>/learning_curve.md (the tables)
and <workdir>/learning_curve.json (every point), and prints the tables; each run's points so far
are also in <workdir>/<source>/curve_points.json after every evaluation.

Times exclude the evaluations. On a shared machine the wall clock is inflated by the other
processes, so the tables also give process CPU seconds / --cores, the estimate of the unloaded
wall time on that many cores. A curve times a fresh run: a workdir that already holds one is
refused (--overwrite replaces the curve's files, not the runs).
"""

import pathlib

from absl import app, flags

from dmbn_jax.analysis import learning_curve
from dmbn_jax.io.atomic import write_json_atomic, write_text_atomic
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.dmbn import settings as dmbn_settings
from dmbn_jax.training.dmbn import trainer as dmbn_train
from experiments import console, datasets, entry, runtime_flags

MD_NAME, JSON_NAME = "learning_curve.md", "learning_curve.json"
POINTS_NAME = "curve_points.json"  # in each run's directory, rewritten at every point

_CONFIG = runtime_flags.define_config_flag(
    "config", None, "DMBN config file, e.g. experiments/configs/quickstart.py (required)."
)
_WORKDIR = flags.DEFINE_string(
    "workdir", None, "Output directory, one run per source in it (required)."
)
_SOURCES = flags.DEFINE_list(
    "sources", [], "Data sources (config.data.source values); default: the config's."
)
_POINTS = flags.DEFINE_integer("points", 8, "Evaluations after step 0 (train.eval_every).")
_CORES = flags.DEFINE_integer(
    "cores", 0, "CPU cores the run uses (CPU seconds are divided by it); 0: this process's."
)
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace an existing learning_curve.md/json.")
_CACHE = runtime_flags.define_compilation_cache_flag()
flags.mark_flags_as_required(["config", "workdir"])
app.call_after_init(console.setup)


def run_name(source: str) -> str:
    """A source's sub-directory: 'simulate', 'reference', 'auto' or a dataset's folder name."""
    return source if source in datasets.SOURCES else pathlib.Path(source).name or "data"


def curve_config(config, source: str, points: int):
    """``config`` on ``source``, evaluated ``points`` times (plus step 0), no figure, one
    checkpoint at the end (saves are not what is timed)."""
    config = config.copy_and_resolve_references()
    steps = int(config.train.steps)
    if points < 1 or points > steps:
        raise ValueError(f"--points must be in [1, train.steps = {steps}], got {points}")
    every = max(steps // points, 1)
    config.data.source = source
    config.train.update(eval_every=every, checkpoint_every=steps, progress=False)
    config.train.log_every = min(int(config.train.log_every), every)
    config.eval.at_start = True
    config.figure.enabled = False
    return config


def check_outputs(workdir: pathlib.Path, runs: dict, overwrite: bool) -> None:
    """Refuse (before any work) a workdir whose runs or curve files already exist."""
    for name in runs:
        if (workdir / name / ckpt_lib.CHECKPOINT_DIR).exists():
            raise FileExistsError(
                f"{workdir / name} already holds a run; a curve times a fresh run: use a new "
                "--workdir"
            )
    for out in (MD_NAME, JSON_NAME):
        if (workdir / out).exists() and not overwrite:
            raise FileExistsError(f"{workdir / out} exists; pass --overwrite to replace it")


def run_curve(config, run_dir: pathlib.Path, cores: int) -> list[dict]:
    """Train ``config`` (a `curve_config`) in ``run_dir``; its curve points."""
    dataset = datasets.resolve_dataset(config.data, run_dir)
    recorder = learning_curve.CurveRecorder(
        config, dataset, cores=cores, label=run_dir.name, out=run_dir / POINTS_NAME
    )
    dmbn_train.train_and_evaluate(config, run_dir, dataset, eval_images=recorder)
    return recorder.points


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    _CACHE()
    base, workdir = _CONFIG.value, pathlib.Path(_WORKDIR.value)
    if str(base.model.get("name", "dmbn")) != "dmbn":
        raise ValueError("a learning curve is for DMBN configs (config.model.name 'dmbn')")
    cores = _CORES.value or learning_curve.cpu_cores()
    sources = _SOURCES.value or [str(base.data.source)]
    runs = {run_name(s): curve_config(base, s, _POINTS.value) for s in sources}
    for config in runs.values():
        dmbn_settings.validate_config(config)  # bad input: an error before any data work
    check_outputs(workdir, runs, _OVERWRITE.value)
    curves, finals = {}, {}
    for name, config in runs.items():
        curves[name] = run_curve(config, workdir / name, cores)
        finals[name] = learning_curve.final_summary(curves[name])
        for row in learning_curve.curve_rows(curves[name][-1:], cores=cores):
            print(f"{name}: {row}", flush=True)
    table = learning_curve.curve_markdown(curves, cores)
    write_text_atomic(workdir / MD_NAME, table)
    write_json_atomic(
        workdir / JSON_NAME,
        {
            "cores": cores,
            "sources": dict(zip(runs, sources, strict=True)),
            "curves": curves,
            "final": finals,
            "config": base.to_dict(),
        },
        indent=1,
    )
    print(table)
    print(f"wrote {workdir / MD_NAME} and {workdir / JSON_NAME}")


if __name__ == "__main__":
    entry.run(main)
