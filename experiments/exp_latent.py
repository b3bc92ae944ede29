"""Paper 5.4: t-SNE of image and joint encodings at snapshots during training + blending ratio.

python -m experiments.exp_latent --workdir=runs/exp --train_steps=150000 \
    --snapshot_steps=0,7000,25000,75000,150000
python -m experiments.exp_latent --workdir=runs/exp_tiny \
    --config=experiments/configs/experiments.py:tiny --train_steps=6 --data=<dataset dir>

Without --snapshot_steps the paper's 0, 7k, 25k, 75k, 150k are scaled to the run's length
(--train_steps or the config's train.steps). Trains one DMBN in stages under <workdir>/latent/,
writes <workdir>/results/latent/{tsne.png,ratio.png,ratio.csv,ratio.md,tsne.npz,info.json} and
prints the table. Shared flags (--split defaults to train here): experiments/cli.py.
"""

from absl import app, flags

from dmbn_jax.analysis import latent
from experiments import cli, console, entry

_STEPS = flags.DEFINE_list("snapshot_steps", [], "Training steps of the snapshots.")
_MAX_STATES = flags.DEFINE_integer("max_states", 4000, "States used by the blending ratio.")

flags.adopt_module_key_flags(cli)  # --help lists the shared flags (--workdir, --data, ...)
app.call_after_init(console.setup)  # plain log lines; orbax's INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    options = latent.Options(
        **cli.eval_options(),
        snapshot_steps=tuple(int(s) for s in _STEPS.value),
        max_states=_MAX_STATES.value,
    )
    common = cli.common_from_flags()
    cli.refuse_given_runs(
        common,
        "exp_latent",
        ("dmbn",),
        "trains its own run in stages (it needs the parameters at several steps)",
    )
    with cli.results_dir(common, latent.NAME) as out:
        dataset = cli.resolve_dataset(common, splits=(options.split_or(latent.SPLIT),))
        trainable = cli.trainable(common, ("dmbn",), dataset, latent.RUNS, final=True)
        table = latent.run(trainable, dataset, options, out)
    print(table)
    print(f"results in {out.final}")


if __name__ == "__main__":
    entry.run(main)
