"""Paper 5.1: long-term prediction from vision only (one image before contact -> whole episode).

python -m experiments.exp_long_term --workdir=runs/exp --dmbn_workdir=runs/dmbn
python -m experiments.exp_long_term --workdir=runs/exp_tiny \
    --config=experiments/configs/experiments.py:tiny --train_steps=100 --data=<dataset dir>

Writes <workdir>/results/long_term/{errors.csv,errors.md,episode_*.png,info.json} and prints the
table. Shared flags: experiments/cli.py.

As shards (dmbn_jax/io/shards.py): the study trains one DMBN, so it is one shard (dmbn-e<drawn
episodes>-f<frames>: train or restore the run, score it and the retrieval baselines, keep the
drawn frames; <workdir>/long_term/shards/):

python -m experiments.exp_long_term --workdir=W --shard=0/1   # the shard, no results folder
python -m experiments.exp_long_term --workdir=W --list        # its state
python -m experiments.exp_long_term --workdir=W --merge       # the table and figures from it

Without --shard / --merge the command runs the shard here, then merges.
docs/results/sweep_shards.md gives the GPU call.
"""

from absl import app, flags

from dmbn_jax.analysis import long_term
from experiments import cli, console, entry, shard_flags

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
    shard_flags.checked_part()  # a bad --shard fails here, before any work

    def plan() -> long_term.Plan:
        dataset = cli.resolve_dataset(common, ("dmbn",), (options.split_or(long_term.SPLIT),))
        config = cli.model_config(common, "dmbn", dataset)

        def get(kind: str):
            return cli.get_model(common, kind, dataset)

        root = common.workdir / long_term.NAME
        return long_term.prepare(config, get, dataset, options, root, common.checkpoint)

    shard_flags.run_sweep("exp_long_term", long_term, common, plan)


if __name__ == "__main__":
    entry.run(main)
