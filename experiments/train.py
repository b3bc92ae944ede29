"""Train a model: dispatches on config.model.name ('dmbn', 'mvae'; see experiments/trainers.py).

python -m experiments.train --config=experiments/configs/dmbn.py --workdir=runs/dmbn \
    [--config.train.steps=...] [--config.data.source=<dataset dir | reference | simulate>]
python -m experiments.train --config=experiments/configs/quickstart.py --workdir=runs/quickstart

The dataset is resolved here (experiments/datasets.py: a directory, the published data imported
into <workdir>/data, or a small simulated set in <workdir>/sim), the trainer's
train_and_evaluate(config, workdir, dataset) trains, and the quickstart figure is written after
it returns (config.figure.enabled). Re-running with the same workdir resumes from its last
checkpoint (the config must match; --config.train.allow_config_change=True overrides).

Uses every visible device (data parallel, config.train.batch_size is the global batch). Several
hosts: the same command on each with --coordinator_address, --num_processes, --process_id (or
JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID; SLURM / Open MPI: detected); see
BUILD.md.
"""

import time

from absl import app, flags

from dmbn_jax.analysis.comparison import validation_summary
from dmbn_jax.figures.quickstart import FIGURE_NAME
from dmbn_jax.training import config_checks as checks
from dmbn_jax.training import sharding
from experiments import console, datasets, entry, runtime_flags, trainers

_CONFIG = runtime_flags.define_config_flag(
    "config",
    None,
    "Config file (get_config()), e.g. experiments/configs/quickstart.py (required). Override "
    "any field with --config.<section>.<field>=<value>; the sections are data, model, train, "
    "eval and figure, every field set and described in experiments/configs/dmbn.py (the "
    "MVAE's: configs/mvae.py), e.g. --config.train.steps=2000, --config.data.source=<dir>.",
)
_WORKDIR = flags.DEFINE_string(
    "workdir",
    None,
    "Directory for checkpoints, logs and figures; resumed if it holds a run (required).",
)
_JOIN = runtime_flags.define_distributed_flags()
_CACHE = runtime_flags.define_compilation_cache_flag()
flags.mark_flags_as_required(["config", "workdir"])
app.call_after_init(console.setup)  # plain progress lines; orbax's INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config = _CONFIG.value
    if trainers.model_name(config) == "dmbn":  # the MVAE's 0 means: train.epochs
        checks.int_at_least(config.train, "steps", 1, "train")
    _JOIN()  # before any other JAX call; a no-op for a single process
    _CACHE()
    start = time.perf_counter()
    result = trainers.train(_CONFIG.value, _WORKDIR.value)
    if not sharding.is_main_process():
        return
    metrics = getattr(result, "eval_metrics", None)
    if metrics:
        print("validation:", {k: round(v, 6) for k, v in sorted(metrics.items())})
    for step, _, message in getattr(result, "collapse_warnings", []):
        print(f"WARNING: training may have collapsed at step {step}: {message}")
    table = None
    if trainers.model_name(config) == "dmbn" and metrics:
        # Whole-trajectory errors on the validation split beside the retrieval baselines.
        dataset = datasets.resolve_dataset(config.data, _WORKDIR.value)  # reuses the import
        table = validation_summary(_WORKDIR.value, dataset)
    figure = f"{_WORKDIR.value}/{FIGURE_NAME}" if trainers.figure_enabled(config) else None
    seconds = time.perf_counter() - start
    print(console.train_summary(_WORKDIR.value, metrics, seconds, figure, table, config))


if __name__ == "__main__":
    entry.run(main)
