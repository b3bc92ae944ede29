"""What the mirror commands (exp_mirror, exp_template_matching, exp_generalization) share: the
config check, the training data (collected once into ``<workdir>/data``, or ``--data``), the two
models trained for every seed by the seed study (``<workdir>/<kind>/seed_<s>``, resumed or
reused when a command runs again with the same --workdir; a finished study is only read, so the
commands may run at once), and the simulated scenario observations. ``share`` deals the study's
runs to processes that train at once (experiments/mirror_train.py).

config.source 'published' (exp_mirror, mirror_shard, mirror_merge, mirror_train): the models
train on the published data, imported once into ``<workdir>/published/data`` (or ``--data``,
an import), into ``<workdir>/published/<kind>/seed_<s>``; the judge's truth is its episodes'
labels from their tracks (`truth`), and its models are also scored on the twin's test episodes
(``<workdir>/data``, collected as for the twin source): the domain gap. Results go to
``<workdir>/results/<name>_published``."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import ml_collections
from absl import flags, logging

from dmbn_jax.analysis.models import Model, load_model
from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.data import Dataset, load_dataset
from dmbn_jax.data.reference_paths import find_reference_src
from dmbn_jax.mirror import labels as mirror_labels
from dmbn_jax.mirror import scenarios as mirror_scenarios
from dmbn_jax.mirror import shards as mirror_shards
from dmbn_jax.mirror import study as mirror_study
from dmbn_jax.mirror.execution import HandRule
from dmbn_jax.mirror.hand_choice import MODE as HAND_CHOICE_MODE
from dmbn_jax.mirror.hand_choice import HandChoice
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.dmbn.multi_seed import (
    STUDY_MODES,
    SUMMARY_NAME,
    parse_seeds,
    run_seed_study,
    seed_config,
    seed_workdir,
)
from dmbn_jax.training.dmbn.settings import validate_config
from envs import collect
from envs.scene import SceneConfig
from experiments import cli, datasets

DATA_DIR = "data"
KINDS = ("image_joint", "image_only")
NEEDS = ("seeds", "collect", "models", "scenarios", "generalization", "physics")
SOURCE_DIRS = {"twin": "", "published": "published"}  # a source's runs under the workdir
TWIN_ONLY = ("twin",)


def source(config: ml_collections.ConfigDict) -> str:
    """The study's source of the robot's own experience (config.source; 'twin' by default)."""
    return str(config.get("source", "twin"))


def source_root(config: ml_collections.ConfigDict, workdir: pathlib.Path) -> pathlib.Path:
    """Where a source's data and models go: the workdir (twin), <workdir>/published."""
    return workdir / SOURCE_DIRS[source(config)]


def results_name(config: ml_collections.ConfigDict, name: str) -> str:
    """The results folder of a study of this source: name (twin), name_published."""
    return name if source(config) == "twin" else f"{name}_{source(config)}"


def check_config(
    config: ml_collections.ConfigDict,
    command: str,
    sources: tuple[str, ...] = mirror_shards.SOURCES,
) -> None:
    """A mirror config (configs/mirror.py) with valid parts, of a source the command runs on;
    ValueError naming what is wrong, before any work."""
    missing = [k for k in NEEDS if k not in config]
    if missing:
        raise ValueError(
            f"{command} needs --config=experiments/configs/mirror.py[:paper|small|tiny] "
            f"(the given config lacks {missing})"
        )
    if source(config) not in mirror_shards.SOURCES:
        raise ValueError(
            f"config.source must be one of {mirror_shards.SOURCES}, got {source(config)!r}"
        )
    if source(config) not in sources:
        raise ValueError(
            f"{command} runs on config.source of {sources} only, got {source(config)!r} (the "
            "published source is the mirror study's: exp_mirror, mirror_shard, mirror_merge)"
        )
    parse_seeds(config.seeds)
    if config.get("seed_study", "auto") not in STUDY_MODES:
        raise ValueError(
            f"config.seed_study must be one of {STUDY_MODES}, got {config.seed_study!r}"
        )
    collect.validate_config(config.collect)
    if config.collect.variant != "default" or config.collect.agent != "self":
        raise ValueError("the training data must be our robot's own actions in the default scene")
    for kind in KINDS:
        validate_config(config.models[kind])
    mirror_scenarios.scenarios_from_config(config.scenarios)
    if config.physics not in ("c", "mjx"):
        raise ValueError(f"config.physics must be 'c' or 'mjx', got {config.physics!r}")
    hand_rule(config)
    hand_choice(config)


def hand_choice(config: ml_collections.ConfigDict) -> HandChoice | None:
    """config.execution.hand = 'val': each image + joint model's rule chosen on its own val
    episodes among config.execution.candidates (dmbn_jax/mirror/hand_choice.py); else None.
    ValueError naming the bad key."""
    execution = config.get("execution")
    try:
        choice = HandChoice.of(execution)
    except ValueError as e:
        raise ValueError(f"config.execution: {e}") from None
    if choice is not None and choice.split not in config.collect.splits:
        raise ValueError(
            f"config.execution.hand={choice.split!r}: the collection has no such split"
        )
    return choice


def hand_rule(config: ml_collections.ConfigDict) -> HandRule:
    """The executions' hand rule (config.execution; the default where a config has none, and
    the training-mean baseline's where each model's is chosen: `hand_choice`); ValueError naming
    the bad key."""
    execution = dict(config.get("execution") or {})
    if execution.get("hand") == HAND_CHOICE_MODE:
        execution = {}
    try:
        return HandRule.of(execution)
    except ValueError as e:
        raise ValueError(f"config.execution: {e}") from None


def training_dataset(
    config: ml_collections.ConfigDict, workdir: pathlib.Path, data: pathlib.Path | None
) -> Dataset:
    """--data if given, else the source's: the twin's collection in <workdir>/data (collected,
    or finished, here), or the published data imported into <workdir>/published/data."""
    if data is not None:
        return load_dataset(data)
    if source(config) == "published":
        out = source_root(config, workdir) / DATA_DIR
        return load_dataset(out) if out.exists() else datasets.import_reference_once(
            published_src(config), out
        )  # fmt: skip
    return twin_collection(config, workdir)


def published_src(config: ml_collections.ConfigDict) -> pathlib.Path:
    """The published data's folder (config.reference_src, else the default places);
    FileNotFoundError naming what was tried."""
    return find_reference_src(
        str(config.get("reference_src", "")),
        given_as="config.reference_src",
        missing="config.source='published'",
        hint="Pass --config.reference_src=<data2020 dir> (or set $DMBN_REFERENCE_DATA), or "
        "--data=<an imported published dataset>.",
    )


def twin_collection(config: ml_collections.ConfigDict, workdir: pathlib.Path) -> Dataset:
    """The twin's collection of config.collect in <workdir>/data (collected, or finished, here):
    the twin source's training data, and the published source's domain-gap episodes."""
    out = workdir / DATA_DIR
    path = out / collect.DATASET_DIR
    if path.exists():
        ds = load_dataset(path)
        if ds.num_episodes == int(config.collect.num_episodes):
            return ds
    collect.collect_dataset(config.collect, out, resume=out.exists(), progress=False)
    return load_dataset(path)


def finished(run: ml_collections.ConfigDict, root: pathlib.Path, seeds: tuple[int, ...]) -> bool:
    """True if every seed's workdir under ``root`` holds this config's run at its last step and
    the study's summary lists exactly these seeds: then the study is only read (no lock), so
    several commands may use one trained study at once. ValueError if a seed's saved config
    differs (as training would raise)."""
    summary = root / SUMMARY_NAME
    if not summary.is_file() or json.loads(summary.read_text()).get("seeds") != list(seeds):
        return False
    steps = int(run.train.steps)
    for s in seeds:
        workdir = seed_workdir(root, s)
        if ckpt_lib.saved_step(workdir) != steps:
            return False
        if not ckpt_lib.check_resume_config(workdir, seed_config(run, s)):
            return False
    return True


def kind_config(
    config: ml_collections.ConfigDict, kind: str, dataset: Dataset
) -> ml_collections.ConfigDict:
    """The training config of model ``kind`` on ``dataset`` (what its seeds' runs record)."""
    run = config.models[kind].copy_and_resolve_references()
    run.data.source = str(dataset.path)
    return run


def train_kind(
    config: ml_collections.ConfigDict,
    workdir: pathlib.Path,
    dataset: Dataset,
    kind: str,
    seeds: tuple[int, ...],
) -> pathlib.Path:
    """Train (or resume) ``seeds`` of model ``kind`` into <workdir>/<kind> (config.seed_study,
    see seed_study.run_seed_study); a finished study is only read. Returns <workdir>/<kind>."""
    run, root = kind_config(config, kind, dataset), source_root(config, workdir) / kind
    if not finished(run, root, seeds):
        run_seed_study(run, root, dataset, seeds, str(config.get("seed_study", "auto")))
    return root


def train_seed(
    config: ml_collections.ConfigDict,
    workdir: pathlib.Path,
    dataset: Dataset,
    kind: str,
    seed: int,
    which: str = "best",
) -> Model:
    """One seed of model ``kind`` trained (or resumed) into <workdir>/<kind>/seed_<s> and
    loaded; a seed already at its last step with this config is only read (no lock), so the
    shards of one study may share a workdir."""
    run, root = kind_config(config, kind, dataset), source_root(config, workdir) / kind
    path = seed_workdir(root, seed)
    done = ckpt_lib.saved_step(path) == int(run.train.steps)
    if not (done and ckpt_lib.check_resume_config(path, seed_config(run, seed))):
        run_seed_study(run, root, dataset, (seed,), str(config.get("seed_study", "auto")))
    return load_model(path, which=which)


def train_models(
    config: ml_collections.ConfigDict,
    workdir: pathlib.Path,
    dataset: Dataset,
    kinds: tuple[str, ...] = KINDS,
    which: str = "best",
) -> dict[str, dict[int, Model]]:
    """kind -> seed -> Model: every seed of config.seeds trained per kind into <workdir>/<kind>
    (`train_kind`)."""
    seeds = parse_seeds(config.seeds)
    out = {}
    for kind in kinds:
        root = train_kind(config, workdir, dataset, kind, seeds)
        out[kind] = {s: load_model(seed_workdir(root, s), which=which) for s in seeds}
    return out


def share(config: ml_collections.ConfigDict, index: int, count: int) -> dict[str, tuple[int, ...]]:
    """Share ``index`` of ``count`` of the study's (kind, seed) runs, dealt round-robin over
    kinds x config.seeds: kind -> its seeds in this share (kinds without any left out)."""
    if count < 1 or not 0 <= index < count:
        raise ValueError(f"a share must be i/n with 0 <= i < n, got {index}/{count}")
    runs = [(k, s) for k in KINDS for s in parse_seeds(config.seeds)][index::count]
    out: dict[str, tuple[int, ...]] = {}
    for kind, seed in runs:
        out[kind] = (*out.get(kind, ()), seed)
    return out


def observations(
    config: ml_collections.ConfigDict, names: tuple[str, ...] = (), jitter: bool = True
):
    """The scenarios (all, or those named; without jitter: the paper's angles only) simulated
    at the training data's image size."""
    scenarios = mirror_scenarios.scenarios_from_config(config.scenarios)
    if names:
        scenarios = [s for s in scenarios if s.name in names]
    if not jitter:
        scenarios = [dataclasses.replace(s, jitter=()) for s in scenarios]
    return mirror_scenarios.simulate(scenarios, int(config.collect.image_size))


def case_names(config: ml_collections.ConfigDict) -> tuple[str, ...]:
    """The scenarios that are Table 1 cases (ValueError if none)."""
    names = tuple(n for n, s in config.scenarios.items() if s.get("case", ""))
    if not names:
        raise ValueError("no scenario has a Table 1 case (config.scenarios.<name>.case)")
    return names


def truth(
    config: ml_collections.ConfigDict, workdir: pathlib.Path, dataset: Dataset, command: str
) -> tuple[mirror_labels.Labels | None, dict[str, Dataset]]:
    """(labels, domain-gap datasets) of the study's source (see `mirror_study.make_context`):
    the twin's, (its own, none); the published', (from its tracks, {published, twin}). Says
    how many training episodes have no angle (left out of the judge's library)."""
    if source(config) == "twin":
        return None, {}
    scene = SceneConfig()
    labels = mirror_labels.dataset_labels(dataset, scene.object_half_height, scene.self_base[2])
    train = dataset.split_indices(str(config.models.image_joint.data.train_split))
    left = labels.unlabelled(train)
    what = f"[{', '.join(str(dataset.infos[int(i)].get('source_folder', i)) for i in left)}]"
    print(
        f"{command}: published source: {len(train) - len(left)} of {len(train)} training "
        f"episodes labelled from their tracks; {len(left)} without an angle left out of the "
        f"judge's library{' ' + what if len(left) else ''}"
    )
    return labels, {"published": dataset, "twin": twin_collection(config, workdir)}


def print_domain_gap(results: pathlib.Path) -> None:
    """The domain-gap table of a published-source study, when it has one."""
    path = results / "domain_gap.md"
    if path.exists():
        print("domain gap (image and joint MSE on the own published test split and on the "
              "twin's test episodes):")  # fmt: skip
        print(path.read_text())


def study_options(config: ml_collections.ConfigDict) -> mirror_study.Options:
    return mirror_study.Options(
        figure_seed=None if int(config.figure_seed) < 0 else int(config.figure_seed),
        num_frames=int(config.num_frames),
        physics=str(config.physics),
        hand=hand_rule(config),
        hand_choice=hand_choice(config),
    )


def results_dir(workdir: pathlib.Path, name: str) -> ResultsDir:
    """<workdir>/results/<name>, refused if it holds results and --overwrite is not given."""
    return ResultsDir(workdir, name, cli.OVERWRITE.value)


def common(
    command: str, sources: tuple[str, ...] = mirror_shards.SOURCES, reads_data: bool = True
) -> tuple[ml_collections.ConfigDict, pathlib.Path, pathlib.Path | None]:
    """(config, workdir, --data) from the shared flags, checked (sources: those the command
    runs on; reads_data: a published source's data must be found, unless --data is given)."""
    if not flags.FLAGS["verbosity"].present:
        logging.set_verbosity(logging.WARNING)  # orbax logs every checkpoint it reads at INFO
    if not cli.WORKDIR.value:
        raise ValueError("--workdir is required")
    config, workdir = cli.CONFIG.value, pathlib.Path(cli.WORKDIR.value)
    check_config(config, command, sources)
    data = pathlib.Path(cli.DATA.value) if cli.DATA.value else None
    if data is not None and not data.is_dir():
        raise FileNotFoundError(f"--data={data} does not exist")
    imported = source_root(config, workdir) / DATA_DIR
    if reads_data and data is None and source(config) == "published" and not imported.exists():
        published_src(config)  # found before any work, or refused
    return config, workdir, data
