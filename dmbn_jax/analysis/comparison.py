"""Retrieval baselines (``dmbn_jax.baselines.retrieval``) as experiment models, and the baseline
rows every whole-trajectory table prints beside DMBN (and the MVAE).

A retrieval "model" holds the training trajectories of the run it is compared with (the same
training episodes, at the model's image size). It answers the same query as DMBN: one state at
the conditioning step -> the whole trajectory, through ``predict_trajectories``:
- pixel-NN compares the observed modality's raw values (images in [0, 1] units, joints in
  dataset units); when both are observed, the image;
- latent-NN compares the DMBN's representation of the observed modalities (each modality's
  encoder alone, or the blended R when both are observed, p = 1/M) of the query with those of
  every training state.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import jax.numpy as jnp
import numpy as np

from dmbn_jax.analysis import metrics
from dmbn_jax.analysis.eval_sets import IMAGE_ONLY, load_eval_set, plus_minus, trajectory_errors
from dmbn_jax.analysis.models import LABELS, Model, encode_states, load_model
from dmbn_jax.analysis.results import markdown_table
from dmbn_jax.baselines import retrieval
from dmbn_jax.training.input_pipeline import load_trajectories
from dmbn_jax.training.types import TrajectoryData

RETRIEVAL_KINDS = ("pixel_nn", "latent_nn")


def _scatter(values: np.ndarray, episode: np.ndarray, step: np.ndarray, shape) -> np.ndarray:
    out = np.zeros((*shape, values.shape[-1]), np.float32)
    out[episode, step] = values
    return out


def _latent_tables(dmbn: Model, data: TrajectoryData) -> dict[str, np.ndarray]:
    """Condition key -> encodings [N, Tmax, L] of every valid state (padding 0)."""
    enc = encode_states(dmbn, data)
    shape = np.asarray(data.t).shape
    tables = {n: _scatter(z, enc.episode, enc.step, shape) for n, z in enc.per_modality.items()}
    tables[retrieval.condition_key({n: 1.0 for n in enc.per_modality})] = _scatter(
        enc.blended, enc.episode, enc.step, shape
    )
    return tables


def retrieval_index(
    kind: str, train: TrajectoryData, dmbn: Model | None = None
) -> retrieval.RetrievalIndex:
    """The device-side index of a ``kind`` baseline over ``train``; latent-NN encodes with
    ``dmbn``."""
    latents = {} if dmbn is None else _latent_tables(dmbn, train)
    return retrieval.RetrievalIndex(
        kind=kind,
        arrays={n: jnp.asarray(x) for n, x in train.arrays.items()},
        lengths=jnp.asarray(train.lengths, jnp.int32),
        latents={k: jnp.asarray(v) for k, v in latents.items()},
        encode=None if dmbn is None else functools.partial(encode_states, dmbn),
    )


def retrieval_models(
    dataset,
    train_split: str,
    like: Model,
    kinds: tuple[str, ...] = RETRIEVAL_KINDS,
    dmbn: Model | None = None,
) -> list[Model]:
    """Retrieval baselines over ``train_split`` of ``dataset`` at ``like``'s modalities and image
    size. latent-NN needs a DMBN (``dmbn``, or ``like`` when it is one); without one it is left
    out."""
    unknown = sorted(set(kinds) - set(RETRIEVAL_KINDS))
    if unknown:
        raise ValueError(f"unknown retrieval kinds {unknown}; known: {list(RETRIEVAL_KINDS)}")
    dmbn = dmbn if dmbn is not None else (like if like.kind == "dmbn" else None)
    train, _ = load_trajectories(dataset, train_split, like.specs)
    out = []
    for kind in kinds:
        if kind == "pixel_nn":
            out.append(Model(kind, like.config, retrieval_index(kind, train)))
        elif dmbn is not None:
            out.append(Model(kind, dmbn.config, retrieval_index(kind, train, dmbn)))
    return out


# ----------------------------------------------------------------------------- tables


def compare_models(
    models: list[Model],
    ev,
    conditions: Mapping[str, Mapping[str, float]],
    chunk_episodes: int = 4,
    reference: str = "pixel_nn",
    extra: Mapping[str, object] | None = None,
) -> tuple[list[dict], list[dict]]:
    """Whole-trajectory MSE of every model on an EvalSet, per conditioning set.

    conditions: label -> availability (e.g. {'image only': {'image': 1}}). Every row holds the
    episode mean and std of each modality's MSE and, for models other than ``reference`` (a
    kind among ``models``), in how many episodes the model's error is below the reference's.
    Returns (csv rows, markdown rows with 'mean ± std' cells).
    """
    rows, md = [], []
    for label, w in conditions.items():
        errors = {m.kind: trajectory_errors(m, ev, w, chunk_episodes) for m in models}
        keys = sorted(k for k in next(iter(errors.values())).steps if k.endswith("/mse"))
        ref = errors.get(reference)
        for m in models:
            err = errors[m.kind]
            row = {**dict(extra or {}), "condition": label, "model": m.label}
            md_row = dict(row)
            for key in keys:
                values = err.per_episode(key)
                col = key.replace("/", "_")
                row[col], row[f"{col}_std"] = metrics.mean_and_spread(values)
                md_row[col] = plus_minus(row[col], row[f"{col}_std"])
                if ref is not None and m.kind != reference:
                    wins = int(np.sum(values < ref.per_episode(key)))
                    row[f"{col}_wins"] = wins
                    md_row[f"{col} < {LABELS[reference]}"] = f"{wins}/{values.size}"
            row["episodes"] = md_row["episodes"] = ev.num_episodes
            rows.append(row)
            md.append(md_row)
    columns = list(dict.fromkeys(k for r in md for k in r))
    md = [{c: r.get(c, "–") for c in columns} for r in md]
    return rows, md


GAP_METRICS = ("image_mse", "joint_mse")


def split_mse(model: Model, dataset, split: str = "test") -> dict[str, float]:
    """Image and joint MSE (episode means; joint nan for a model without joints) of `model` on
    `dataset`'s `split`, conditioned on one image as its training's evaluation is
    (config.eval), with `compare_models`: how a model is scored on its own data and on another
    world's (the domain gap), and the number of episodes."""
    ev = load_eval_set(dataset, split, model.specs, model.config.eval)
    rows, _ = compare_models([model], ev, {"image only": IMAGE_ONLY})
    return {k: float(rows[0].get(k, np.nan)) for k in GAP_METRICS} | {"episodes": ev.num_episodes}


def with_retrieval(models: list[Model], dataset, train_split: str) -> list[Model]:
    """``models`` followed by the retrieval baselines over ``train_split`` (latent-NN from the
    first DMBN among ``models``; pixel-NN at the first model's modalities and image size)."""
    dmbn = next((m for m in models if m.kind == "dmbn"), None)
    return [*models, *retrieval_models(dataset, train_split, models[0], dmbn=dmbn)]


def validation_summary(workdir, dataset, which: str = "best", chunk_episodes: int = 4) -> str:
    """Markdown table of a trained DMBN run (its ``dataset``, resolved) on its validation split,
    beside pixel-NN and latent-NN retrieval over its training split: image only and all
    modalities observed at the conditioning step."""
    model = load_model(workdir, which=which)
    config = model.config
    ev = load_eval_set(dataset, config.data.eval_split, model.specs, config.eval)
    models = with_retrieval([model], dataset, config.data.train_split)
    conditions = {"image only": IMAGE_ONLY, "all": {n: 1.0 for n in model.specs}}
    _, md = compare_models(models, ev, conditions, chunk_episodes)
    return markdown_table(md)
