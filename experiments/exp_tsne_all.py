"""Paper appendix D: t-SNE of all training trajectories' encodings (push/grasp, start/end marked).

python -m experiments.exp_tsne_all --workdir=runs/exp --dmbn_workdir=runs/dmbn
python -m experiments.exp_tsne_all --workdir=runs/exp_tiny \
    --config=experiments/configs/experiments.py:tiny --data=<dataset dir>

Writes <workdir>/results/tsne_all/{tsne_all.png,neighbours.csv,neighbours.md,tsne_all.npz,
blending_ratio.txt,info.json} and prints the table. Shared flags (--split defaults to train
here): dmbn_jax/analysis/cli.py.
"""

from absl import app, flags

from dmbn_jax.analysis import cli, tsne_all

_NEIGHBOURS = flags.DEFINE_integer("neighbours", 5, "k of the nearest-neighbour agreement.")


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    print(tsne_all.run(cli.common_from_flags(), tsne_all.Options(neighbours=_NEIGHBOURS.value)))


if __name__ == "__main__":
    app.run(main)
