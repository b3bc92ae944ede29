"""Flags shared by the experiment commands (experiments/exp_*.py) and what they resolve to.

Defined once here (absl refuses a flag defined by two modules), so every experiment command can
be imported into one process (the tests do). Each command adds only flags of its own.

Models: ``--dmbn_workdir`` / ``--mvae_workdir`` name trained runs; without them the command
trains what it needs into ``<workdir>/dmbn`` / ``<workdir>/mvae`` with ``--config``'s settings
(resuming a run that is already there; ``--train_steps`` sets the length). Data: ``--data`` names
a dataset directory; without it the data of a given run (its ``config.data.source``) or of the
config ('reference': the published data, imported once into ``<workdir>/data``) are used.
"""

from __future__ import annotations

import dataclasses
import pathlib

import ml_collections
from absl import flags
from ml_collections import config_flags

from dmbn_jax.analysis.models import Model, load_model, train_model
from dmbn_jax.data import load_dataset
from dmbn_jax.training import data_source

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = str(REPO_ROOT / "experiments" / "configs" / "experiments.py")

CONFIG = config_flags.DEFINE_config_file(
    "config", f"{DEFAULT_CONFIG}:paper", "Experiments config (experiments/configs/experiments.py)."
)
WORKDIR = flags.DEFINE_string("workdir", None, "Output folder: results/ and any trained model.")
DMBN_WORKDIR = flags.DEFINE_string("dmbn_workdir", None, "A trained DMBN run (else trained).")
MVAE_WORKDIR = flags.DEFINE_string("mvae_workdir", None, "A trained MVAE run (else trained).")
TRAIN_STEPS = flags.DEFINE_integer(
    "train_steps", None, "Training steps of the models trained here (default: the config's)."
)
DATA = flags.DEFINE_string("data", None, "Dataset directory (default: the run's / config's).")
SPLIT = flags.DEFINE_string("split", None, "Split to evaluate (default: each experiment's).")
MAX_EPISODES = flags.DEFINE_integer("max_episodes", 0, "Use the first N episodes (0 = all).")
CHECKPOINT = flags.DEFINE_enum("checkpoint", "best", ["best", "latest"], "Which checkpoint.")
CHUNK = flags.DEFINE_integer("chunk_episodes", 4, "Episodes per prediction call.")
SEED = flags.DEFINE_integer("seed", 0, "Seed of t-SNE and of any subsampling.")
PERPLEXITY = flags.DEFINE_float("tsne_perplexity", 30.0, "t-SNE perplexity.")
TSNE_ITERS = flags.DEFINE_integer("tsne_iters", 1000, "t-SNE iterations (>= 250).")
OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace existing results of this experiment.")


@dataclasses.dataclass(frozen=True)
class Common:
    """The shared flags' values (see the flag help). split None = the experiment's default."""

    workdir: pathlib.Path
    config: ml_collections.ConfigDict
    dmbn_workdir: pathlib.Path | None = None
    mvae_workdir: pathlib.Path | None = None
    train_steps: int | None = None
    data: pathlib.Path | None = None
    split: str | None = None
    max_episodes: int = 0
    checkpoint: str = "best"
    chunk_episodes: int = 4
    seed: int = 0
    tsne_perplexity: float = 30.0
    tsne_iters: int = 1000
    overwrite: bool = False

    def __post_init__(self):
        for name in ("dmbn_workdir", "mvae_workdir", "data"):
            path = getattr(self, name)
            if path is not None and not pathlib.Path(path).is_dir():
                raise FileNotFoundError(f"--{name}={path} does not exist")
        if self.train_steps is not None and self.train_steps < 0:
            raise ValueError(f"--train_steps must be >= 0, got {self.train_steps}")
        if self.max_episodes < 0 or self.chunk_episodes < 1:
            raise ValueError("--max_episodes must be >= 0 and --chunk_episodes >= 1")
        if self.tsne_iters < 250 or self.tsne_perplexity <= 0:
            raise ValueError("--tsne_iters must be >= 250 and --tsne_perplexity > 0")
        for key in ("dmbn", "mvae"):
            if key not in self.config:
                raise ValueError(f"--config has no '{key}' section (use configs/experiments.py)")


def common_from_flags() -> Common:
    """Common options from the parsed flags (--workdir is required)."""
    if not WORKDIR.value:
        raise ValueError("--workdir is required")

    def path(flag):
        return None if not flag.value else pathlib.Path(flag.value)

    return Common(
        workdir=pathlib.Path(WORKDIR.value),
        config=CONFIG.value,
        dmbn_workdir=path(DMBN_WORKDIR),
        mvae_workdir=path(MVAE_WORKDIR),
        train_steps=TRAIN_STEPS.value,
        data=path(DATA),
        split=SPLIT.value,
        max_episodes=MAX_EPISODES.value,
        checkpoint=CHECKPOINT.value,
        chunk_episodes=CHUNK.value,
        seed=SEED.value,
        tsne_perplexity=PERPLEXITY.value,
        tsne_iters=TSNE_ITERS.value,
        overwrite=OVERWRITE.value,
    )


def run_config(common: Common, kind: str, source: str | None = None) -> ml_collections.ConfigDict:
    """The training config of `kind` ('dmbn' | 'mvae') with --train_steps and a data source."""
    config = common.config[kind].copy_and_resolve_references()
    if common.train_steps is not None:
        config.train.steps = int(common.train_steps)
    if source is not None:
        config.data.source = str(source)
    return config


def given_workdir(common: Common, kind: str) -> pathlib.Path | None:
    return {"dmbn": common.dmbn_workdir, "mvae": common.mvae_workdir}[kind]


def resolve_dataset(common: Common, kinds: tuple[str, ...] = ("dmbn",)):
    """The experiment's dataset: --data, else the first given run's data, else the config's."""
    if common.data is not None:
        return load_dataset(common.data)
    for kind in kinds:
        workdir = given_workdir(common, kind)
        if workdir is not None:
            from dmbn_jax.training import checkpoint as ckpt_lib

            run = ckpt_lib.load_config(workdir)
            return data_source.resolve_dataset(run.data, workdir)
    return data_source.resolve_dataset(run_config(common, kinds[0]).data, common.workdir)


def get_model(common: Common, kind: str, dataset) -> Model:
    """The given run of `kind`, or one trained on `dataset` into <workdir>/<kind>."""
    workdir = given_workdir(common, kind)
    if workdir is not None:
        return load_model(workdir, which=common.checkpoint)
    config = run_config(common, kind, source=str(dataset.path))
    return train_model(config, common.workdir / kind, which=common.checkpoint)


def check_same_shapes(models: list[Model]) -> None:
    """Models compared on one evaluation set must agree on their modalities' shapes."""
    shapes = [{n: s.shape for n, s in m.specs.items()} for m in models]
    if any(s != shapes[0] for s in shapes[1:]):
        raise ValueError(
            "the models differ in modalities or image size, so their errors are not comparable: "
            + "; ".join(f"{m.label}: {s}" for m, s in zip(models, shapes, strict=True))
        )
