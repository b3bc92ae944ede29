"""Train a model: dispatches on config.model.name ('dmbn', 'mvae', ...; see training/registry.py).

python -m experiments.train --config=experiments/configs/dmbn.py --workdir=runs/dmbn \
    [--config.train.steps=...] [--config.data.source=<dataset dir>]
python -m experiments.train --config=experiments/configs/quickstart.py --workdir=runs/quickstart

Re-running with the same workdir resumes from its last checkpoint (the config must match;
--config.train.allow_config_change=True overrides).

Uses every visible device (data parallel, config.train.batch_size is the global batch). Several
hosts: the same command on each with --coordinator_address, --num_processes, --process_id (or
JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID; SLURM / Open MPI: detected); see
BUILD.md.
"""

import time

from absl import app, flags, logging
from ml_collections import config_flags

from dmbn_jax import compilation_cache
from dmbn_jax.training import parallel
from dmbn_jax.training.registry import get_trainer

_CONFIG = config_flags.DEFINE_config_file("config", None, "Config file (get_config()).")
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory for checkpoints, logs and figures.")
_JOIN = parallel.define_distributed_flags()
_CACHE = compilation_cache.define_flag()
flags.mark_flags_as_required(["config", "workdir"])


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    _JOIN()  # before any other JAX call; a no-op for a single process
    _CACHE()
    if not flags.FLAGS["verbosity"].present:
        logging.set_verbosity(logging.WARNING)  # orbax logs every save at INFO
    config = _CONFIG.value
    trainer = get_trainer(config.model.get("name", "dmbn"))
    start = time.perf_counter()
    result = trainer(config, _WORKDIR.value)
    logging.info("finished in %.1f s", time.perf_counter() - start)
    if not parallel.is_main_process():
        return
    metrics = getattr(result, "eval_metrics", None)
    if metrics:
        print("validation:", {k: round(v, 6) for k, v in sorted(metrics.items())})
    for step, _, message in getattr(result, "collapse_warnings", []):
        print(f"WARNING: training may have collapsed at step {step}: {message}")
    if config.model.get("name", "dmbn") == "dmbn":
        from dmbn_jax.analysis.baselines import validation_summary

        # Whole-trajectory errors (MSE) on the validation split beside retrieval baselines.
        print(f"validation ({config.data.eval_split}), whole trajectories vs retrieval:")
        print(validation_summary(_WORKDIR.value))
    print(f"wall time: {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    app.run(main)
