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
"""

from absl import app, flags

from dmbn_jax.analysis import horizon
from experiments import cli, console, entry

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
    with cli.results_dir(common, horizon.NAME) as out:
        kinds = ("dmbn", "mvae")
        dataset = cli.resolve_dataset(common, kinds, (options.split_or(horizon.SPLIT),))
        models = [cli.get_model(common, k, dataset) for k in kinds]
        table = horizon.run(models, dataset, options, out)
    print(table)
    print(f"results in {out.final}")


if __name__ == "__main__":
    entry.run(main)
