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

from absl import app, flags, logging
from ml_collections import config_flags

from dmbn_jax.training import sharding
from experiments import entry, runtime_flags, trainers

_CONFIG = config_flags.DEFINE_config_file("config", None, "Config file (get_config()).")
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for checkpoints, logs and figures.")
_JOIN = runtime_flags.define_distributed_flags()
_CACHE = runtime_flags.define_compilation_cache_flag()
flags.mark_flags_as_required(["config", "workdir"])


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    _JOIN()  # before any other JAX call; a no-op for a single process
    _CACHE()
    if not flags.FLAGS["verbosity"].present:
        logging.set_verbosity(logging.WARNING)  # orbax logs every save at INFO
    start = time.perf_counter()
    result = trainers.train(_CONFIG.value, _WORKDIR.value)
    logging.info("finished in %.1f s", time.perf_counter() - start)
    if not sharding.is_main_process():
        return
    metrics = getattr(result, "eval_metrics", None)
    if metrics:
        print("validation:", {k: round(v, 6) for k, v in sorted(metrics.items())})
    print(f"wall time: {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    entry.run(main)
