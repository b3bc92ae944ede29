"""Train several seeds of one config (dmbn_jax/training/dmbn/multi_seed.py), on the dataset
config.data.source names (experiments/datasets.py).

python -m experiments.seed_study --config=experiments/configs/quickstart.py \
    --workdir=runs/seeds --seeds=0,1,2 [--mode=auto|vmap|sequential] [--seed_devices=0]
    [--config.train.steps=...]

--mode=auto: one seed after another, unless there is one device per seed (then vmapped over
the devices); a vmapped seed runs ~10x slower per seed on one GPU, ~5x on a CPU.

Writes <workdir>/seed_<s>/ per seed (a train_and_evaluate workdir: checkpoints, metrics) and
<workdir>/seed_study.json (last validation metrics per seed, mean and std). Rerunning resumes.
Multi-host: the same flags as experiments/train.py (--coordinator_address, --num_processes,
--process_id or the JAX_* env vars; see BUILD.md).
"""

import time

import numpy as np
from absl import app, flags

from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training import sharding
from dmbn_jax.training.dmbn.multi_seed import (
    STUDY_MODES,
    SUMMARY_NAME,
    parse_seeds,
    run_seed_study,
    seed_config,
    seed_workdir,
)
from dmbn_jax.training.dmbn.settings import validate_config
from experiments import console, datasets, entry, runtime_flags

_CONFIG = runtime_flags.define_config_flag(
    "config", None, "Config file (get_config()), e.g. experiments/configs/quickstart.py (required)."
)
_WORKDIR = flags.DEFINE_string(
    "workdir", None, "Directory holding one workdir per seed (required)."
)
_SEEDS = flags.DEFINE_string("seeds", "0,1,2", "Comma-separated seeds.")
_SEED_DEVICES = flags.DEFINE_integer(
    "seed_devices", 0, "Devices on the mesh's 'seed' axis (0: gcd(#seeds, #devices))."
)
_MODE = flags.DEFINE_enum(
    "mode", "auto", list(STUDY_MODES), "auto: sequential unless one device per seed (vmapped)."
)
_JOIN = runtime_flags.define_distributed_flags()
flags.mark_flags_as_required(["config", "workdir"])
app.call_after_init(console.setup)  # plain progress lines; orbax's INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    _JOIN()
    config, workdir = _CONFIG.value, _WORKDIR.value
    start = time.perf_counter()
    seeds = parse_seeds(_SEEDS.value)
    validate_config(config)  # bad input stops here, before any data is imported or simulated
    for seed in seeds:
        ckpt_lib.check_resume_config(seed_workdir(workdir, seed), seed_config(config, seed))
    dataset = datasets.resolve_dataset(config.data, workdir)
    result = run_seed_study(config, workdir, dataset, seeds, _MODE.value, _SEED_DEVICES.value)
    if sharding.is_main_process():
        first = next(iter(result.eval_metrics.values()))
        keys = [k for k in ("image/image_mse", "image/joint_mse") if k in first]
        for seed, metrics in result.eval_metrics.items():
            errors = " ".join(f"{k} {metrics[k]:.4g}" for k in keys)
            collapsed = len(result.collapse_warnings.get(seed, []))
            print(
                f"seed {seed}: validation loss {metrics['loss']:.6g} {errors} "
                f"collapse warnings {collapsed}"
            )
        for k in keys:
            values = np.array([m[k] for m in result.eval_metrics.values()])
            print(
                f"{k}: mean {values.mean():.4g} std {values.std():.4g} "
                f"min {values.min():.4g} max {values.max():.4g}"
            )
        print(f"wall time: {time.perf_counter() - start:.1f} s")
        print(f"outputs in {workdir}: {SUMMARY_NAME} (metrics per seed, mean, std), seed_<s>/")
        print(f"view with: tensorboard --logdir {workdir}  (pip install -e '.[viz]')")


if __name__ == "__main__":
    entry.run(main)
