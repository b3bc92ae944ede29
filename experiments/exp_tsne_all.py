"""Paper appendix D: t-SNE of all training trajectories' encodings (push/grasp, start/end marked).

python -m experiments.exp_tsne_all --workdir=runs/exp --dmbn_workdir=runs/dmbn
python -m experiments.exp_tsne_all --workdir=runs/exp_tiny \
    --config=experiments/configs/experiments.py:tiny --data=<dataset dir>

Writes <workdir>/results/tsne_all/{tsne_all.png,neighbours.csv,neighbours.md,tsne_all.npz,
blending_ratio.txt,info.json} and prints the table. Shared flags (--split defaults to train
here): experiments/cli.py.
"""

from absl import app, flags

from dmbn_jax.analysis import tsne_all
from experiments import cli, console, entry

_NEIGHBOURS = flags.DEFINE_integer("neighbours", 5, "k of the nearest-neighbour agreement.")

flags.adopt_module_key_flags(cli)  # --help lists the shared flags (--workdir, --data, ...)
app.call_after_init(console.setup)  # plain log lines; orbax's INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    options = tsne_all.Options(**cli.eval_options(), neighbours=_NEIGHBOURS.value)
    common = cli.common_from_flags()
    with cli.results_dir(common, tsne_all.NAME) as out:
        dataset = cli.resolve_dataset(common, ("dmbn",), (options.split_or(tsne_all.SPLIT),))
        model = cli.get_model(common, "dmbn", dataset)
        table = tsne_all.run(model, dataset, options, out)
    print(table)
    print(f"results in {out.final}")


if __name__ == "__main__":
    entry.run(main)
