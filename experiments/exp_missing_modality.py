"""Paper 5.2: missing-modality prediction vs training-set size, DMBN vs MVAE vs retrieval.

python -m experiments.exp_missing_modality --workdir=runs/exp
python -m experiments.exp_missing_modality --workdir=runs/exp_small \
    --config=experiments/configs/experiments.py:small
python -m experiments.exp_missing_modality --workdir=runs/exp_tiny \
    --config=experiments/configs/experiments.py:tiny --sizes=2,4 --seeds=0,1 --data=<dataset dir>

The sweep is the config's ``missing_modality.sizes`` / ``.seeds`` unless --sizes / --seeds are
given: the paper's 5,10,20,40,80 x seeds 0,1,2 in ``paper``; 10,20,80 x seed 0 in ``small``
(run times: docs/results/horizon_missing_modality_cpu.md). Trains DMBN and MVAE on each
size and seed (runs under <workdir>/missing_modality/, reused when re-run), evaluates on the
test split, writes <workdir>/results/missing_modality/{runs,summary}.{csv,md},
missing_modality.png, info.json and prints the summary. Shared flags: experiments/cli.py.

As shards (dmbn_jax/io/shards.py; one per model kind, size and seed, which trains and scores its
run, the DMBN's shard the retrieval baselines too; files <workdir>/missing_modality/shards/):

python -m experiments.exp_missing_modality --workdir=W --shard=1/4   # every 4th, from the 2nd
python -m experiments.exp_missing_modality --workdir=W --list        # the shards and their state
python -m experiments.exp_missing_modality --workdir=W --merge       # the tables, from any shards

Without --shard / --merge the command runs every shard in this process, then merges (a rerun
skips the finished shards). docs/results/sweep_shards.md gives a SLURM array and GPU calls.
"""

import ml_collections
from absl import app, flags

from dmbn_jax.analysis import missing_modality
from experiments import cli, console, entry, shard_flags

_SIZES = flags.DEFINE_list(
    "sizes", None, "Training-set sizes (default: the config's missing_modality.sizes)."
)
_SEEDS = flags.DEFINE_list(
    "seeds",
    None,
    "Seeds, one run per size and seed (default: the config's missing_modality.seeds).",
)
_MODELS = flags.DEFINE_list(
    "models",
    ["dmbn", "mvae", "pixel_nn", "latent_nn"],
    "Models to compare: trained (dmbn, mvae) and retrieval over the same trajectories.",
)

flags.adopt_module_key_flags(cli)  # --help lists the shared flags (--workdir, --data, ...)
app.call_after_init(console.setup)  # plain log lines; orbax's INFO hidden


def sweep(config: ml_collections.ConfigDict) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(sizes, seeds): --sizes / --seeds where given, else the config's missing_modality."""
    given = {"sizes": _SIZES.value, "seeds": _SEEDS.value}
    section = config.get("missing_modality")
    if section is None and None in given.values():
        raise ValueError(
            "--config has no 'missing_modality' section (sizes, seeds); give --sizes and "
            "--seeds or use configs/experiments.py"
        )
    values = {k: v if v is not None else section[k] for k, v in given.items()}
    return tuple(tuple(int(x) for x in values[k]) for k in ("sizes", "seeds"))


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    common = cli.common_from_flags()
    sizes, seeds = sweep(common.config)
    options = missing_modality.Options(
        **cli.eval_options(), sizes=sizes, seeds=seeds, models=tuple(_MODELS.value)
    )
    cli.refuse_given_runs(
        common, "exp_missing_modality", ("dmbn", "mvae"), "trains one run per size and seed"
    )
    shard_flags.checked_part()  # a bad --shard fails here, before any work

    def plan() -> missing_modality.Sweep:
        dataset = cli.resolve_dataset(common)
        trainable = cli.trainable(common, options.trained, dataset, missing_modality.RUNS)
        return missing_modality.prepare(trainable, dataset, options)

    shard_flags.run_sweep("exp_missing_modality", missing_modality, common, plan)


if __name__ == "__main__":
    entry.run(main)
