"""The gate's curve: own-action recognition (gate.py) against training steps, each point a
run of that many steps (its own learning-rate schedule), as shards (dmbn_jax/io/shards.py)
of (steps, kind, seed), so the points may come from several processes or machines.

python -m experiments.mirror_gate_curve --config=experiments/configs/mirror.py:small \\
    --workdir=runs/mirror_curve --steps=1500,4000,8000 --curve_kinds=image_joint [--shard=i/n]

Collects <workdir>/data if it is not there, trains <workdir>/curve/steps_<n>/<kind>/seed_<s>
(config.seeds), gates each run on its own test episodes, writes
<workdir>/curve/shards/<name>.json and prints the curve of every finished point
(<workdir>/curve/gate_curve.{csv,md}; each test episode's verdicts in
gate_curve_episodes.{csv,md}); --report: only print it.
"""

from __future__ import annotations

from absl import app, flags

from dmbn_jax.analysis.models import Model
from dmbn_jax.analysis.results import csv_text, markdown_table
from dmbn_jax.io import shards
from dmbn_jax.io.atomic import write_text_atomic
from dmbn_jax.mirror import gate as mirror_gate
from dmbn_jax.mirror import shards as mirror_shards
from dmbn_jax.mirror import study as mirror_study
from dmbn_jax.training.dmbn.multi_seed import parse_seeds
from dmbn_jax.training.dmbn.settings import validate_config
from experiments import entry, mirror_setup, shard_flags

STEPS = flags.DEFINE_list("steps", ["1500", "4000", "8000"], "Training steps of each point.")
_KINDS = flags.DEFINE_list("curve_kinds", ["image_joint"], "Models, of image_joint, image_only.")
_REPORT = flags.DEFINE_bool("report", False, "Only print the curve of the finished points.")
CURVE_DIR = "curve"


def curve_shards(config, steps, kinds) -> list[shards.Shard]:
    key = mirror_shards.fingerprint(config)
    return [
        shards.Shard(
            f"steps{n}-{kind}-seed{s}", {"steps": n, "kind": kind, "seed": s, "config": key}
        )  # fmt: skip
        for n in steps
        for s in parse_seeds(config.seeds)
        for kind in kinds
    ]


def train_point(config, workdir, dataset, steps: int, kind: str, seed: int) -> Model:
    """The curve's run of `steps` training steps (its own schedule) of model `kind` and `seed`,
    trained (or reused) into <workdir>/curve/steps_<steps>/<kind>/seed_<seed> and loaded."""
    config = config.copy_and_resolve_references()
    train = config.models[kind].train
    every = max(steps // 2, 1)
    train.update(steps=steps, eval_every=every, checkpoint_every=min(every, 1000), log_every=every)
    root = workdir / CURVE_DIR / f"steps_{steps}"
    return mirror_setup.train_seed(config, root, dataset, kind, seed)


class Point:
    def __init__(self, config, workdir, dataset):
        self.config, self.workdir, self.dataset = config, workdir, dataset
        self._ctx = None

    def ctx(self):
        if self._ctx is None:
            run = mirror_setup.kind_config(self.config, "image_joint", self.dataset)
            specs = validate_config(run).model.specs
            options = mirror_setup.study_options(self.config)
            self._ctx = mirror_study.make_context(
                self.dataset, specs, run.eval, run.data.train_split, (), options
            )
        return self._ctx

    def __call__(self, shard: shards.Shard) -> dict:
        n, kind, seed = shard.spec["steps"], shard.spec["kind"], shard.spec["seed"]
        model = train_point(self.config, self.workdir, self.dataset, n, kind, seed)
        gate, episodes, _ = mirror_study.gate_unit(kind, seed, model, self.ctx())
        return mirror_gate.gate_curve_row(n, gate) | {"episodes": episodes}


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config, workdir, data = mirror_setup.common("mirror_gate_curve", mirror_setup.TWIN_ONLY)
    try:
        steps = [int(s) for s in STEPS.value]
    except ValueError:
        raise ValueError(f"--steps must be integers, got {STEPS.value}") from None
    if not steps or min(steps) < 1:
        raise ValueError(f"--steps must be positive, got {steps}")
    unknown = sorted(set(_KINDS.value) - set(mirror_setup.KINDS))
    if unknown:
        raise ValueError(f"--curve_kinds: unknown {unknown}; use some of {mirror_setup.KINDS}")
    every = curve_shards(config, steps, _KINDS.value)
    root = workdir / CURVE_DIR
    if not _REPORT.value:
        mine = shards.part(every, *shard_flags.part())
        dataset = mirror_setup.training_dataset(config, workdir, data)
        shards.run_shards(root, mine, Point(config, workdir, dataset))
    found, missing = shards.read_shards(root, every)
    rows, episodes = [], []
    for d in found.values():
        result = dict(d["result"])
        # points written before the per-episode gate have no episodes
        episodes += [{"step": result["step"]} | e for e in result.pop("episodes", ())]
        rows.append(result | {"seconds": round(d["seconds"])})
    if episodes:
        write_text_atomic(root / "gate_curve_episodes.csv", csv_text(episodes))
        write_text_atomic(root / "gate_curve_episodes.md", markdown_table(episodes))
    if rows:
        write_text_atomic(root / "gate_curve.csv", csv_text(rows))
        print(write_text_atomic(root / "gate_curve.md", markdown_table(rows)).read_text())
    if missing:
        print(f"mirror_gate_curve: {len(missing)} points missing: {', '.join(missing)}")


if __name__ == "__main__":
    entry.run(main)
