"""Ablation of the DMBN recipe beside retrieval baselines: the loss reduction, the
image-encoder ReLU, target sampling, the std parameterisation, the lr schedule, availability.

python -m experiments.exp_ablation --workdir=runs/ablation_small \
    --config=experiments/configs/experiments.py:small          # 64x64, 2 CPU cores, < 60 min
python -m experiments.exp_ablation --workdir=runs/ablation \
    --config=experiments/configs/experiments.py:paper          # 128x128, a GPU
    [--variants=recipe,std_authors,...] [--train_steps=N] [--data=<dataset dir>]

GPU (one H100, < 10 minutes: the recipe at the paper size for 20k steps in bfloat16, then val
and test beside pixel-NN / latent-NN with per-episode wins on test):
python -m experiments.exp_ablation --workdir=runs/ablation_gpu \
    --config=experiments/configs/experiments.py:paper --variants=recipe --train_steps=20000 \
    --config.dmbn.model.dtype=bfloat16 --config.dmbn.train.progress=False

Trains every variant of config.ablation (experiments/configs/ablation.py) under
<workdir>/ablation/<variant> (reused when re-run), evaluates on val and test conditioned on one
image just before contact, and writes <workdir>/results/ablation/{ablation.csv,ablation.md,
info.json}: val and test errors beside pixel-NN and latent-NN retrieval and the training mean.
Shared flags: experiments/cli.py.

As shards (dmbn_jax/io/shards.py; one per variant, named by it, which trains and scores it, the
recipe's shard the retrieval baselines and the training mean too; <workdir>/ablation/shards/):

python -m experiments.exp_ablation --config=...:paper --workdir=W --shard=0/3   # every 3rd
python -m experiments.exp_ablation --config=...:paper --workdir=W --list        # their state
python -m experiments.exp_ablation --config=...:paper --workdir=W --merge       # the table

Without --shard / --merge the command runs every shard in this process, then merges (a rerun
skips the finished shards). docs/results/sweep_shards.md gives a SLURM array and GPU calls.
"""

from absl import app, flags

from dmbn_jax.analysis import ablation
from experiments import cli, console, entry, shard_flags

_VARIANTS = flags.DEFINE_list("variants", [], "Variants to train (default: the config's).")

flags.adopt_module_key_flags(cli)  # --help lists the shared flags (--workdir, --data, ...)
app.call_after_init(console.setup)  # plain log lines; orbax's INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    options = ablation.Options(**cli.eval_options(), variants=tuple(_VARIANTS.value))
    common = cli.common_from_flags()
    cli.refuse_given_runs(common, "exp_ablation", ("dmbn", "mvae"), "trains its variants")
    if "ablation" not in common.config:
        raise ValueError("--config has no 'ablation' section (use configs/experiments.py)")
    shard_flags.checked_part()  # a bad --shard fails here, before any work
    variants = common.config.ablation

    def plan() -> ablation.Plan:
        dataset = cli.resolve_dataset(common)
        trainable = cli.trainable(common, ("dmbn",), dataset, ablation.RUNS)
        if common.train_steps is None and int(variants.get("train_steps", 0)) > 0:
            trainable.configs["dmbn"].train.steps = int(variants.train_steps)
        return ablation.prepare(trainable, variants, dataset, options, common.checkpoint)

    shard_flags.run_sweep("exp_ablation", ablation, common, plan)


if __name__ == "__main__":
    entry.run(main)
