"""The domain gap between the published frames and the twin's, as a model sees it.

python -m experiments.domain_gap --config=experiments/configs/quickstart.py \
    --workdir=runs/domain_gap [--twin_episodes=100] [--split=test]

Paper size (one GPU run of at most 9 minutes per model):
python -m experiments.domain_gap --config=experiments/configs/dmbn.py \
    --config.train.time_limit_s=240 --workdir=runs/domain_gap_paper

Trains (or restores: a workdir is resumed, a finished one used as it is) one model of --config
on the published data (<workdir>/published) and one on twin episodes collected by our world
(<workdir>/twin_data: --twin_episodes pushes and grasps, alternating as the published ones, at
the published image size, split 80/10/10 as the collector splits), then scores each on both
test splits, conditioned as the training's own evaluation is (config.eval: one image before
contact), with the evaluation experiments.train's summary uses (analysis.comparison
.compare_models). Prints, per model, image and joint MSE on its own data and on the other's,
and their ratio (the target at paper size: the published-trained model on twin episodes within
2x its own image MSE and 3x its joint MSE).
"""

import copy
import pathlib

from absl import app, flags

from dmbn_jax.analysis.comparison import split_mse
from dmbn_jax.analysis.models import load_model
from dmbn_jax.data import load_dataset
from experiments import console, datasets, entry, runtime_flags, trainers
from experiments.configs import collect as collect_config

_CONFIG = runtime_flags.define_config_flag(
    "config", None, "Training config (get_config()), e.g. experiments/configs/quickstart.py."
)
_WORKDIR = flags.DEFINE_string("workdir", None, "Runs and the twin dataset go here (resumed).")
_EPISODES = flags.DEFINE_integer("twin_episodes", 100, "twin episodes collected (push/grasp)")
_SEED = flags.DEFINE_integer("twin_seed", 0, "the twin collection's seed")
_SPLIT = flags.DEFINE_string("split", "test", "split scored on both datasets")
_CACHE = runtime_flags.define_compilation_cache_flag()
flags.mark_flags_as_required(["config", "workdir"])
app.call_after_init(console.setup)

PUBLISHED_IMAGE_SIZE = 128
TARGETS = {"image_mse": 2.0, "joint_mse": 3.0}  # at paper size: twin / published, at most
TWIN_DATA = "twin_data"


def twin_dataset(workdir: pathlib.Path, episodes: int, seed: int):
    """Twin episodes collected once into <workdir>/twin_data (reused when there)."""
    collect = entry.import_simulator()
    out = workdir / TWIN_DATA
    if (out / collect.DATASET_DIR).exists():
        return load_dataset(out / collect.DATASET_DIR)
    config = collect_config.get_config()
    config.num_episodes = episodes
    config.image_size = PUBLISHED_IMAGE_SIZE
    config.seed = seed
    config.contact_sheet = False
    collect.collect_dataset(config, out, progress=False)
    return load_dataset(out / collect.DATASET_DIR)


def run_config(config, source: str):
    """`config` training on `source`; a finished run in its workdir is used as it is."""
    config = copy.deepcopy(config)
    config.data.source = source
    config.train.allow_finished = True
    config.train.progress = False
    if "figure" in config:
        config.figure.enabled = False
    return config


def score(workdir: pathlib.Path, dataset, split: str) -> dict[str, float]:
    """Image and joint MSE of the model in `workdir` on `dataset`'s `split`, image only."""
    return split_mse(load_model(workdir), dataset, split)


def format_gap(scores: dict[str, dict[str, dict[str, float]]]) -> str:
    """scores[trained on][scored on] -> a table with the ratios other / own."""
    lines = [
        f"{'trained on':<12}{'metric':<11}{'own test':>11}{'other test':>12}{'ratio':>8}"
        f"{'target':>9}"
    ]
    for trained, row in scores.items():
        other = next(k for k in row if k != trained)
        for metric, bound in TARGETS.items():
            own, far = row[trained][metric], row[other][metric]
            ratio = far / max(own, 1e-12)
            target = f"<= {bound:g}x" if trained == "published" else "-"
            lines.append(
                f"{trained:<12}{metric:<11}{own:>11.5f}{far:>12.5f}{ratio:>7.1f}x{target:>9}"
            )
    episodes = {k: v["episodes"] for k, v in next(iter(scores.values())).items()}
    lines.append(f"test episodes: {episodes}; conditioned on one image (config.eval)")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config = _CONFIG.value
    if trainers.model_name(config) != "dmbn":
        raise ValueError(f"--config must train a DMBN, got model {trainers.model_name(config)!r}")
    if _EPISODES.value < 20:
        raise ValueError(f"--twin_episodes must be >= 20 (a test split), got {_EPISODES.value}")
    _CACHE()
    workdir = pathlib.Path(_WORKDIR.value)
    twin = twin_dataset(workdir, _EPISODES.value, _SEED.value)
    runs = {"published": "reference", "twin": str(twin.path)}
    data = {}
    for name, source in runs.items():
        cfg = run_config(config, source)
        trainers.train(cfg, workdir / name)
        data[name] = datasets.resolve_dataset(cfg.data, workdir / name)
    scores = {
        trained: {on: score(workdir / trained, data[on], _SPLIT.value) for on in runs}
        for trained in runs
    }
    print(format_gap(scores))


if __name__ == "__main__":
    entry.run(main)
