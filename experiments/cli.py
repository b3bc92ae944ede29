"""Flags shared by the experiment commands (experiments/exp_*.py) and what they resolve to: the
dataset, the trained models, the options of the analyses (dmbn_jax/analysis/).

Defined once here (absl refuses a flag defined by two modules), so every experiment command can
be imported into one process (the tests do). Each command adds only flags of its own.

Models: ``--dmbn_workdir`` / ``--mvae_workdir`` name trained runs; without them the command
trains what it needs into ``<workdir>/dmbn`` / ``<workdir>/mvae`` with ``--config``'s settings
(resuming a run that is already there; ``--train_steps`` sets the length). Data: ``--data`` names
a dataset directory; without it the data of a given run (its ``config.data.source``) or of the
config ('reference': the published data, imported once into ``<workdir>/data``) are used
(experiments/datasets.py).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

import jax
import ml_collections
from absl import flags

from dmbn_jax.analysis.models import Model, Trainable, load_model, model_kind
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import Dataset, load_dataset
from dmbn_jax.training import checkpoint as ckpt_lib
from experiments import datasets, runtime_flags, trainers

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = str(REPO_ROOT / "experiments" / "configs" / "experiments.py")

CONFIG = runtime_flags.define_config_flag(
    "config",
    f"{DEFAULT_CONFIG}:paper",
    "Experiments config (experiments/configs/experiments.py:<paper|small|tiny>).",
)
WORKDIR = flags.DEFINE_string(
    "workdir", None, "Output folder: results/ and any trained model (required)."
)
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
    """Where models and data come from and where results go (see the flag help)."""

    workdir: pathlib.Path
    config: ml_collections.ConfigDict
    dmbn_workdir: pathlib.Path | None = None
    mvae_workdir: pathlib.Path | None = None
    train_steps: int | None = None
    data: pathlib.Path | None = None
    checkpoint: str = "best"
    overwrite: bool = False

    def __post_init__(self):
        for name in ("dmbn_workdir", "mvae_workdir", "data"):
            path = getattr(self, name)
            if path is not None and not pathlib.Path(path).is_dir():
                raise FileNotFoundError(f"--{name}={path} does not exist")
        if self.train_steps is not None and self.train_steps < 0:
            raise ValueError(f"--train_steps must be >= 0, got {self.train_steps}")
        for key in ("dmbn", "mvae"):
            if key not in self.config:
                raise ValueError(f"--config has no '{key}' section (use configs/experiments.py)")


def eval_options() -> dict:
    """The analyses' shared options (analysis.eval_sets.EvalOptions fields) from the flags."""
    return dict(
        split=SPLIT.value,
        max_episodes=MAX_EPISODES.value,
        chunk_episodes=CHUNK.value,
        seed=SEED.value,
        tsne_perplexity=PERPLEXITY.value,
        tsne_iters=TSNE_ITERS.value,
    )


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
        checkpoint=CHECKPOINT.value,
        overwrite=OVERWRITE.value,
    )


def results_dir(common: Common, name: str) -> ResultsDir:
    """The experiment's atomic output folder <workdir>/results/<name> (refuses to overwrite
    existing results unless --overwrite)."""
    return ResultsDir(common.workdir, name, common.overwrite)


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


def refuse_given_runs(common: Common, command: str, kinds: tuple[str, ...], why: str) -> None:
    """ValueError if a trained run of ``kinds`` was given to a command that trains its own."""
    given = [f"--{k}_workdir" for k in kinds if given_workdir(common, k) is not None]
    if given:
        raise ValueError(
            f"{command} {why}; it takes no {'/'.join(given)} (re-run with the same --workdir "
            "to reuse its runs)"
        )


def resolve_dataset(
    common: Common, kinds: tuple[str, ...] = ("dmbn",), splits: tuple[str, ...] = ()
) -> Dataset:
    """The experiment's dataset: --data, else the first given run's data, else the config's.
    ValueError, before any training, if it lacks one of ``splits`` (what the experiment
    evaluates) or a split the runs of ``kinds`` it will train need (data.train_split and
    data.eval_split)."""
    dataset = _dataset(common, kinds)
    needed = list(splits)
    for kind in kinds:
        if given_workdir(common, kind) is None:
            data = run_config(common, kind).data
            needed += [data.train_split, data.eval_split]
    missing = sorted({s for s in needed if s not in dataset.splits})
    if missing:
        raise ValueError(
            f"{dataset.path} has no split {', '.join(map(repr, missing))}; "
            f"splits: {sorted(dataset.splits)}"
        )
    return dataset


def _dataset(common: Common, kinds: tuple[str, ...]) -> Dataset:
    if common.data is not None:
        return load_dataset(common.data)
    for kind in kinds:
        workdir = given_workdir(common, kind)
        if workdir is not None:
            return datasets.run_dataset(workdir)
    return datasets.resolve_dataset(run_config(common, kinds[0]).data, common.workdir)


def train_model(
    config: ml_collections.ConfigDict, workdir: str | os.PathLike, which: str = "best"
) -> Model:
    """Train (or resume / finish) a run with the registered trainer, then restore it."""
    trainers.train(config, workdir)
    return load_model(workdir, which=which)


def train_final(config: ml_collections.ConfigDict, workdir: str | os.PathLike) -> Model:
    """Train (or resume / finish) a run; the model at its last step (not its best)."""
    result = trainers.train(config, workdir)
    kind = model_kind(config)
    return Model(kind, config, jax.device_get(result.state.params), pathlib.Path(workdir))


def model_config(common: Common, kind: str, dataset: Dataset) -> ml_collections.ConfigDict:
    """The config of the run ``get_model`` returns (the given run's, else the one trained
    here), read before any training."""
    workdir = given_workdir(common, kind)
    if workdir is not None:
        return ckpt_lib.load_config(workdir)
    return run_config(common, kind, source=str(dataset.path))


def get_model(common: Common, kind: str, dataset: Dataset) -> Model:
    """The given run of `kind`, or one trained on `dataset` into <workdir>/<kind>."""
    workdir = given_workdir(common, kind)
    if workdir is not None:
        return load_model(workdir, which=common.checkpoint)
    config = run_config(common, kind, source=str(dataset.path))
    return train_model(config, common.workdir / kind, which=common.checkpoint)


def trainable(
    common: Common, kinds: tuple[str, ...], dataset: Dataset, runs: str, final: bool = False
) -> Trainable:
    """Run configs of ``kinds`` on ``dataset``, trained under <workdir>/<runs>; ``final``: the
    models at their last step (else --checkpoint's)."""

    def best(config, workdir):
        return train_model(config, workdir, which=common.checkpoint)

    return Trainable(
        configs={k: run_config(common, k, str(dataset.path)) for k in kinds},
        train=train_final if final else best,
        runs_dir=common.workdir / runs,
    )
