"""Run shards of the mirror study: each trains one (kind, seed) run, gates and judges it on this
machine, and writes <workdir>/shards/<name>.json (dmbn_jax/io/shards.py); the baseline's
shard judges the training-mean prediction. A rerun skips the finished shards.

python -m experiments.mirror_shard --config=experiments/configs/mirror.py:tiny --workdir=W
python -m experiments.mirror_shard ... --shard=1/4    # every 4th shard, from the second
python -m experiments.mirror_shard ... --list         # the study's shards and their state
python -m experiments.mirror_merge --config=... --workdir=W   # the tables, from any shards

Collects <workdir>/data first if it is not there (run one shard process first, or
`python -m experiments.mirror_train --kinds= ...`, before several start at once). The figures of
the first seed (config.figure_seed) go to <workdir>/shards/figures/. docs/results/mirror_shards.md
gives a SLURM array and the one-GPU commands.

--config.source=published: the shards of the published source (named published-...; figures in
<workdir>/shards/figures_published/), beside the twin's in the same workdir; each model shard
also scores its model on the twin's test episodes (the domain gap). See
docs/results/mirror_published_source.md.
"""

from __future__ import annotations

import pathlib
import sys

from absl import app

from dmbn_jax.io import shards
from dmbn_jax.io.atomic import atomic_path
from dmbn_jax.mirror import shards as mirror_shards
from dmbn_jax.mirror import study as mirror_study
from dmbn_jax.training.dmbn.multi_seed import parse_seeds
from dmbn_jax.training.dmbn.settings import validate_config
from experiments import entry, mirror_setup, shard_flags

SHARD = shard_flags.SHARD  # --shard, --list: shared with the other sharded studies
FIGURES_DIR = "figures"


class Worker:
    """Runs one shard (`__call__`); the shared inputs (observations, library, calibration
    episodes) are made once per process, at the first shard that needs them."""

    def __init__(self, config, workdir: pathlib.Path, dataset):
        self.config, self.workdir, self.dataset = config, workdir, dataset
        self.options = mirror_setup.study_options(config)
        seeds = parse_seeds(config.seeds)
        self.figure_seed = (
            min(seeds) if self.options.figure_seed is None else self.options.figure_seed
        )
        self._ctx = None

    @property
    def ctx(self) -> mirror_study.Context:
        if self._ctx is None:
            run = mirror_setup.kind_config(self.config, "image_joint", self.dataset)
            specs = validate_config(run).model.specs
            observations = mirror_setup.observations(self.config)
            labels, gap = mirror_setup.truth(
                self.config, self.workdir, self.dataset, "mirror_shard"
            )
            self._ctx = mirror_study.make_context(
                self.dataset, specs, run.eval, run.data.train_split, observations, self.options,
                labels, gap,
            )  # fmt: skip
        return self._ctx

    def __call__(self, shard: shards.Shard) -> dict:
        kind = shard.spec["kind"]
        if kind == mirror_shards.BASELINE:
            unit, _ = mirror_study.baseline_unit(self.ctx)
            return unit
        seed = int(shard.spec["seed"])
        model = mirror_setup.train_seed(self.config, self.workdir, self.dataset, kind, seed)
        keep = seed == self.figure_seed
        unit, judged = mirror_study.judge_unit(kind, seed, model, self.ctx, keep=keep)
        if keep:
            self.save_figures(judged, kind)
        return unit

    def save_figures(self, judged, kind: str) -> None:
        out = figures_dir(self.config, self.workdir)
        out.mkdir(parents=True, exist_ok=True)
        figs = mirror_study.figures(judged, self.ctx.executor, self.options)
        for label, fig in figs.items():
            with atomic_path(out / f"fig_{label.removeprefix('fig:')}_{kind}.png") as tmp:
                fig.savefig(tmp, dpi=150)


def figures_dir(config, workdir: pathlib.Path) -> pathlib.Path:
    """<workdir>/shards/figures (the twin source), figures_<source> (another)."""
    source = mirror_setup.source(config)
    return (
        workdir
        / shards.SHARDS_DIR
        / (FIGURES_DIR if source == "twin" else f"{FIGURES_DIR}_{source}")
    )


def study(config) -> list[shards.Shard]:
    """The shards of the config's source (mirror_shards.study_shards)."""
    seeds = parse_seeds(config.seeds)
    return mirror_shards.study_shards(
        config, mirror_setup.KINDS, seeds, mirror_setup.source(config)
    )


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config, workdir, data = mirror_setup.common("mirror_shard")
    index, count = shard_flags.part()
    every = study(config)
    if shard_flags.LIST.value:
        shard_flags.print_list(workdir, every)
        return
    mine = shards.part(every, index, count)
    if not mine:
        print(f"mirror_shard: part {index}/{count} of {len(every)} shards is empty")
        return
    dataset = mirror_setup.training_dataset(config, workdir, data)
    status = shards.run_shards(workdir, mine, Worker(config, workdir, dataset))
    done = sum(v == "done" for v in status.values())
    print(f"mirror_shard: {done} of {len(mine)} shards run here, {len(mine) - done} skipped")
    sys.stdout.flush()


if __name__ == "__main__":
    entry.run(main)
