"""Paper 5.3: error vs prediction step (steps away from the conditioning step), DMBN vs MVAE.

python -m experiments.exp_horizon --workdir=runs/exp --dmbn_workdir=runs/dmbn \
    --mvae_workdir=runs/mvae
python -m experiments.exp_horizon --workdir=runs/exp_small \
    --config=experiments/configs/experiments.py:small
python -m experiments.exp_horizon --workdir=runs/exp_tiny \
    --config=experiments/configs/experiments.py:tiny --data=<dataset dir>

Without trained runs it trains a DMBN and an MVAE on the data's training split (run times at
``small``: docs/results/horizon_missing_modality_cpu.md).

Writes <workdir>/results/horizon/{by_step,overall,summary}.{csv,md}, horizon.png, info.json and
prints the summary. Shared flags: experiments/cli.py.

As shards (dmbn_jax/io/shards.py; one per model kind, which trains or restores its run and scores
it, the DMBN's shard the retrieval baselines too; files <workdir>/horizon/shards/):

python -m experiments.exp_horizon --workdir=W --shard=0/2   # the DMBN's shard (1/2: the MVAE's)
python -m experiments.exp_horizon --workdir=W --list        # the shards and their state
python -m experiments.exp_horizon --workdir=W --merge       # the tables, from any shards

Without --shard / --merge the command runs every shard in this process, then merges (a rerun
skips the finished shards). docs/results/sweep_shards.md gives a SLURM array and GPU calls.
"""

from absl import app, flags

from dmbn_jax.analysis import horizon
from experiments import cli, console, entry, shard_flags

_CONDITION = flags.DEFINE_string(
    "condition", "all", "Observed at the conditioning step: 'all' or one modality (e.g. image)."
)
_METRIC = flags.DEFINE_string("metric", "mse", "Error plotted and tabulated (mse, mae, mae_255).")

flags.adopt_module_key_flags(cli)  # --help lists the shared flags (--workdir, --data, ...)
app.call_after_init(console.setup)  # plain log lines; orbax's INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    options = horizon.Options(
        **cli.eval_options(), condition=_CONDITION.value, metric=_METRIC.value
    )
    common = cli.common_from_flags()
    shard_flags.checked_part()  # a bad --shard fails here, before any work

    def plan() -> horizon.Plan:
        kinds = ("dmbn", "mvae")
        dataset = cli.resolve_dataset(common, kinds, (options.split_or(horizon.SPLIT),))
        configs = {k: cli.model_config(common, k, dataset) for k in kinds}

        def get(kind: str):
            return cli.get_model(common, kind, dataset)

        root = common.workdir / horizon.NAME
        return horizon.prepare(configs, get, dataset, options, root, common.checkpoint)

    shard_flags.run_sweep("exp_horizon", horizon, common, plan)


if __name__ == "__main__":
    entry.run(main)
