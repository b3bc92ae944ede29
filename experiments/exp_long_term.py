"""Paper 5.1: long-term prediction from vision only (one image before contact -> whole episode).

python -m experiments.exp_long_term --workdir=runs/exp --dmbn_workdir=runs/dmbn
python -m experiments.exp_long_term --workdir=runs/exp_tiny \
    --config=experiments/configs/experiments.py:tiny --train_steps=100 --data=<dataset dir>

Writes <workdir>/results/long_term/{errors.csv,errors.md,episode_*.png,info.json} and prints the
table. Shared flags: experiments/cli.py.
"""

from absl import app, flags

from dmbn_jax.analysis import long_term
from experiments import cli, console, entry

_NUM_FRAMES = flags.DEFINE_integer("num_frames", 8, "Frames shown per episode.")
_EPISODES = flags.DEFINE_list(
    "episodes", [], "Positions in the split to draw (default: first push and first grasp)."
)

flags.adopt_module_key_flags(cli)  # --help lists the shared flags (--workdir, --data, ...)
app.call_after_init(console.setup)  # plain log lines; orbax's INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    options = long_term.Options(
        **cli.eval_options(),
        num_frames=_NUM_FRAMES.value,
        episodes=tuple(int(e) for e in _EPISODES.value),
    )
    common = cli.common_from_flags()
    with cli.results_dir(common, long_term.NAME) as out:
        dataset = cli.resolve_dataset(common, ("dmbn",), (options.split_or(long_term.SPLIT),))
        model = cli.get_model(common, "dmbn", dataset)
        table = long_term.run(model, dataset, options, out)
    print(table)
    print(f"results in {out.final}")


if __name__ == "__main__":
    entry.run(main)
