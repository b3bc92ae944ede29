"""Paper 5.2: missing-modality prediction vs training-set size, DMBN vs MVAE vs retrieval.

python -m experiments.exp_missing_modality --workdir=runs/exp --sizes=5,10,20,40,80 --seeds=0,1,2
python -m experiments.exp_missing_modality --workdir=runs/exp_tiny \
    --config=experiments/configs/experiments.py:tiny --sizes=2,4 --seeds=0,1 --data=<dataset dir>

Trains DMBN and MVAE on each size and seed (runs under <workdir>/missing_modality/, reused when
re-run), evaluates on the test split, writes <workdir>/results/missing_modality/
{runs,summary}.{csv,md}, missing_modality.png, info.json and prints the summary.
Shared flags: experiments/cli.py.
"""

from absl import app, flags

from dmbn_jax.analysis import missing_modality
from experiments import cli, console, entry

_SIZES = flags.DEFINE_list("sizes", ["5", "10", "20", "40", "80"], "Training-set sizes.")
_SEEDS = flags.DEFINE_list("seeds", ["0", "1", "2"], "Seeds (one run per size and seed).")
_MODELS = flags.DEFINE_list(
    "models",
    ["dmbn", "mvae", "pixel_nn", "latent_nn"],
    "Models to compare: trained (dmbn, mvae) and retrieval over the same trajectories.",
)

flags.adopt_module_key_flags(cli)  # --help lists the shared flags (--workdir, --data, ...)
app.call_after_init(console.setup)  # plain log lines; orbax's INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    options = missing_modality.Options(
        **cli.eval_options(),
        sizes=tuple(int(s) for s in _SIZES.value),
        seeds=tuple(int(s) for s in _SEEDS.value),
        models=tuple(_MODELS.value),
    )
    common = cli.common_from_flags()
    cli.refuse_given_runs(
        common, "exp_missing_modality", ("dmbn", "mvae"), "trains one run per size and seed"
    )
    with cli.results_dir(common, missing_modality.NAME) as out:
        dataset = cli.resolve_dataset(common)
        trainable = cli.trainable(common, options.trained, dataset, missing_modality.RUNS)
        table = missing_modality.run(trainable, dataset, options, out)
    print(table)
    print(f"results in {out.final}")


if __name__ == "__main__":
    entry.run(main)
