"""Does a throughput setting train as well? Validation errors after a fixed number of target
samples, per batch size B and targets per trajectory K, against the paper's B = 1, K = 1.

Every setting sees the same number of target samples (``--target_samples`` = steps x B x K),
each with every learning rate of ``--learning_rates`` and every seed of ``--seeds`` (the seeds
at once: dmbn_jax/training/dmbn/multi_seed.py); per setting the learning rate with the lowest
mean validation loss is chosen (validation split only; test is never looked at). Prints two
Markdown tables: every run (mean +- std over seeds of the validation loss and the
whole-trajectory MSEs conditioned on both modalities), and the chosen rows with their
difference to B = 1, K = 1 in units of the difference's standard error ('held' when the
setting is not worse by more than 2 standard errors on any of the three).

CPU scale (the default: a small model at 32x32, 65,536 target samples, 3 seeds; about 30 min
on 2 cores, most of it the 65,536 steps of B = 1):
python -m benchmarks.batch_quality --workdir=runs/batch_quality
Paper model (a GPU): --model=paper --image_size=128 --target_samples=... --settings=...
Runs go to <workdir>/B<b>_K<k>_lr<lr>/ (seed-study workdirs); a finished one is read back,
not retrained, so an interrupted study resumes; a run whose loss became non-finite is
recorded as diverged. The table is also written to
<workdir>/batch_quality.md.
"""

from __future__ import annotations

import json
import math
import pathlib
import time

import ml_collections
from absl import app, flags, logging

from dmbn_jax.model import image_modality_config, paper_model_config, vector_modality_config
from dmbn_jax.model.config import PAPER_JOINT_SCALE
from dmbn_jax.training.dmbn.multi_seed import SUMMARY_NAME, parse_seeds, train_seeds
from dmbn_jax.training.dmbn.settings import validate_config
from dmbn_jax.training.loop import NonFiniteLossError
from experiments import datasets, entry
from experiments.configs import dmbn

_WORKDIR = flags.DEFINE_string("workdir", None, "Directory of the study's runs.")
_DATA = flags.DEFINE_string(
    "data", "auto", "config.data.source: a dataset directory, 'reference', 'simulate', 'auto'."
)
_MODEL = flags.DEFINE_enum("model", "small", ["small", "paper"], "Model sizes.")
_IMAGE_SIZE = flags.DEFINE_integer("image_size", 32, "Model image size (data block-averaged).")
_SETTINGS = flags.DEFINE_list(
    "settings", ["1x1", "8x4", "32x4", "32x32", "128x32"], "BxK settings; the first is the base."
)
_SAMPLES = flags.DEFINE_integer("target_samples", 65536, "Target samples per run (steps B K).")
_LRS = flags.DEFINE_list("learning_rates", ["1e-4", "3e-4", "1e-3", "3e-3"], "Adam rates.")
_SEEDS = flags.DEFINE_string("seeds", "0,1,2", "Seeds, trained at once per run.")
_UPSAMPLE = flags.DEFINE_string("upsample_conv", "fused", "config.model.upsample_conv.")
_STEM = flags.DEFINE_string("encoder_stem", "direct", "config.model.encoder_stem.")
_DTYPE = flags.DEFINE_string("dtype", "float32", "config.model.dtype.")
flags.mark_flags_as_required(["workdir"])

DIVERGED = "diverged.txt"  # a run that stopped on a non-finite loss (its message)
METRICS = (("loss", "val NLL"), ("all/image_mse", "image MSE"), ("all/joint_mse", "joint MSE"))


def small_model_config(image_size: int) -> ml_collections.ConfigDict:
    """The paper's structure, small: four conv stages each way, 32-d latents."""
    model = ml_collections.ConfigDict()
    model.name = "dmbn"
    model.latent_dim = 32
    model.decoder_dense = 128  # a (S/16) x (S/16) x 128 (S/16)^-2 start grid
    model.shared_dense = True
    model.std_param = "softplus"
    model.modalities = ml_collections.ConfigDict()
    model.modalities.image = image_modality_config(
        image_size, encoder=(8, 16, 32, 32), decoder=(32, 32, 16, 8), refine=()
    )
    model.modalities.joint = vector_modality_config(
        7, scale=PAPER_JOINT_SCALE, encoder=(32, 32), decoder=(64, 32)
    )
    return model


def parse_setting(text: str) -> tuple[int, int]:
    """'32x4' -> (32, 4)."""
    try:
        b, k = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"a setting is BxK (e.g. 32x4), got {text!r}") from None
    if b < 1 or k < 1:
        raise ValueError(f"B and K must be >= 1, got {text!r}")
    return b, k


def run_config(b: int, k: int, lr: float) -> ml_collections.ConfigDict:
    """The paper config with the study's model, B, K, rate and a fixed sample budget."""
    config = dmbn.get_config()
    if _MODEL.value == "paper":
        config.model = paper_model_config(_IMAGE_SIZE.value)
        config.model.name = "dmbn"
    else:
        config.model = small_model_config(_IMAGE_SIZE.value)
    config.model.dtype = _DTYPE.value
    config.model.upsample_conv = _UPSAMPLE.value
    config.model.encoder_stem = _STEM.value
    config.data.source = _DATA.value
    steps = _SAMPLES.value // (b * k)
    config.train.update(
        steps=steps,
        batch_size=b,
        num_targets=k,
        learning_rate=lr,
        log_every=max(steps // 10, 1),
        eval_every=steps,
        checkpoint_every=steps,
        keep_checkpoints=1,
        progress=False,
    )
    config.eval.at_start = False
    config.eval.chunk_episodes = 5
    config.figure.enabled = False
    return config


def study(workdir: pathlib.Path, b: int, k: int, lr: float, seeds, dataset) -> dict | None:
    """seed_study.json of one run (trained unless already finished); None if it diverged."""
    run = workdir / f"B{b}_K{k}_lr{lr:g}"
    summary, diverged = run / SUMMARY_NAME, run / DIVERGED
    if diverged.exists():
        return None
    if not summary.exists():
        start = time.perf_counter()
        try:
            train_seeds(run_config(b, k, lr), run, dataset, seeds)
        except NonFiniteLossError as e:
            diverged.write_text(str(e) + "\n")
            return None
        logging.warning("B=%d K=%d lr=%g: %.0f s", b, k, lr, time.perf_counter() - start)
    return json.loads(summary.read_text())


def cell(summary: dict | None, key: str) -> str:
    if summary is None:
        return "diverged"
    return f"{summary['mean'][key]:.4g} +- {summary['std'][key]:.2g}"


def z_worse(row: dict, base: dict, key: str, n: int) -> float:
    """(row - base) / standard error of the difference of two means over n seeds."""
    se = math.sqrt((row["std"][key] ** 2 + base["std"][key] ** 2) / max(n - 1, 1))
    diff = row["mean"][key] - base["mean"][key]
    return diff / se if se > 0 else (0.0 if diff == 0 else math.copysign(math.inf, diff))


def tables(results: dict, settings: list[tuple[int, int]], n: int) -> str:
    """The two Markdown tables (see module doc)."""
    names = " | ".join(label for _, label in METRICS)
    lines = [
        f"Target samples per run: {_SAMPLES.value:,}; model: {_MODEL.value} "
        f"{_IMAGE_SIZE.value}x{_IMAGE_SIZE.value}; seeds: {n}; validation split.",
        "",
        f"| B | K | steps | lr | {names} |",
        "|---|---|---|---|" + "---|" * len(METRICS),
    ]
    chosen = {}
    for (b, k), runs in results.items():
        for lr, s in runs.items():
            cells = " | ".join(cell(s, key) for key, _ in METRICS)
            lines.append(f"| {b} | {k} | {_SAMPLES.value // (b * k)} | {lr:g} | {cells} |")
        finished = [(lr, s) for lr, s in runs.items() if s is not None]
        if finished:
            chosen[(b, k)] = min(finished, key=lambda kv: kv[1]["mean"]["loss"])
    if settings[0] not in chosen:
        return "\n".join(lines + ["", "Every run of the base setting diverged."])
    base_lr, base = chosen[settings[0]]
    b0, k0 = settings[0]
    lines += [
        "",
        f"Best rate per setting, against B={b0} K={k0} (lr {base_lr:g}): z = (setting - base) "
        "/ standard error; held = no metric worse by more than 2.",
        "",
        f"| B | K | lr | {names} | z ({', '.join(label for _, label in METRICS)}) | held |",
        "|---|---|---|" + "---|" * len(METRICS) + "---|---|",
    ]
    for (b, k), (lr, s) in chosen.items():
        z = [z_worse(s, base, key, n) for key, _ in METRICS]
        cells = " | ".join(cell(s, key) for key, _ in METRICS)
        zs = ", ".join(f"{v:+.1f}" for v in z)
        lines.append(f"| {b} | {k} | {lr:g} | {cells} | {zs} | {'yes' if max(z) <= 2 else 'no'} |")
    return "\n".join(lines)


def main(argv) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    if not flags.FLAGS["verbosity"].present:
        logging.set_verbosity(logging.WARNING)
    workdir = pathlib.Path(_WORKDIR.value)
    settings = [parse_setting(s) for s in _SETTINGS.value]
    lrs = [float(x) for x in _LRS.value]
    seeds = parse_seeds(_SEEDS.value)
    for b, k in settings:  # every config is checked before any data work
        if _SAMPLES.value < b * k:
            raise ValueError(f"--target_samples {_SAMPLES.value} is less than one step of {b}x{k}")
        validate_config(run_config(b, k, lrs[0]))
    dataset = datasets.resolve_dataset(run_config(*settings[0], lrs[0]).data, workdir)
    results = {
        (b, k): {lr: study(workdir, b, k, lr, seeds, dataset) for lr in lrs} for b, k in settings
    }
    text = tables(results, settings, len(seeds))
    print(text)
    out = workdir / "batch_quality.md"
    tmp = out.with_suffix(".md.tmp")
    tmp.write_text(text + "\n")
    tmp.replace(out)


if __name__ == "__main__":
    entry.run(main)
