# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Exploring a trained DMBN
#
# Restore a training run, condition it on frames and joint values of your choice, query whole
# trajectories for many episodes at once with `jax.vmap`, plot them, and make an animated GIF of
# the imagined frames next to the true ones.
#
# Parameters come from environment variables (so that the same file runs as a notebook, as a
# script and in `tests/test_notebook.py`):
#
# | variable | meaning | default |
# | --- | --- | --- |
# | `DMBN_WORKDIR` | a DMBN training workdir (from `experiments.train`) | `runs/quickstart` |
# | `DMBN_DATA` | dataset directory (else the run's own `config.data.source`) | |
# | `DMBN_SPLIT` | split to look at | `test` |
# | `DMBN_EPISODES` | positions in the split, comma separated | `0,1` |
# | `DMBN_OUT` | where figures and the GIF go | `<workdir>/explore` |
#
# This file is the source; `experiments/explore.ipynb` is generated from it with
# `jupytext --to ipynb experiments/explore.py`.

# %%
import os
import pathlib

import imageio.v2 as imageio
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from dmbn_jax.analysis import metrics
from dmbn_jax.analysis.evaluation import load_eval_set
from dmbn_jax.analysis.figures import style, vector_labels
from dmbn_jax.data import load_dataset
from dmbn_jax.data.atomic import atomic_path
from dmbn_jax.inference import pack_observations, predict_batch, restore
from dmbn_jax.model import DMBN, DMBNConfig, from_model_units
from experiments import datasets

WORKDIR = pathlib.Path(os.environ.get("DMBN_WORKDIR", "runs/quickstart"))
DATA = os.environ.get("DMBN_DATA", "")
SPLIT = os.environ.get("DMBN_SPLIT", "test")
EPISODES = [int(e) for e in os.environ.get("DMBN_EPISODES", "0,1").split(",") if e.strip()]
OUT = pathlib.Path(os.environ.get("DMBN_OUT", "") or WORKDIR / "explore")
OUT.mkdir(parents=True, exist_ok=True)
print(f"run {WORKDIR}, split {SPLIT!r}, episodes {EPISODES}, outputs in {OUT}")

# %% [markdown]
# ## Restore the run and load the episodes
#
# `restore` gives the run's config and its best parameters. The episodes come at the model's
# image size, with the training code's conditioning step (the step just before contact).

# %%
config, params = restore(WORKDIR)
model_config = DMBNConfig.from_config(config.model)  # the typed, validated model config
specs = model_config.specs
dataset = load_dataset(DATA) if DATA else datasets.resolve_dataset(config.data, WORKDIR)
ev = load_eval_set(dataset, SPLIT, specs, config.eval).take(EPISODES)
lengths = np.asarray(ev.data.lengths)
print("modalities:", {n: s.shape for n, s in specs.items()})
print("episodes:", list(zip(ev.actions, lengths.tolist(), ev.cond.tolist(), strict=True)))

# %% [markdown]
# ## Choose the observations
#
# Each modality may be observed at its own steps. Here: the image just before contact and the
# joints at the first step, so the model has to combine what it sees with where the arm started.

# %%
rows = np.arange(ev.num_episodes)
t = np.asarray(ev.data.t)
image_steps = ev.cond[:, None]  # [S, 1]
joint_steps = np.zeros((ev.num_episodes, 1), np.int64)  # [S, 1]
observations = {
    "image": (
        t[rows[:, None], image_steps],
        np.asarray(ev.data.arrays["image"])[rows[:, None], image_steps],
    ),
    "joint": (
        t[rows[:, None], joint_steps],
        np.asarray(ev.data.arrays["joint"])[rows[:, None], joint_steps],
    ),
}
availability = np.ones(len(specs), np.float32)  # w = 1 for every modality (model order)
obs, obs_t, obs_mask = pack_observations(specs, observations)
print({n: v.shape for n, v in obs.items()}, obs_t.shape)

# %% [markdown]
# ## Query whole trajectories with `vmap`
#
# `query` predicts ONE trajectory: its observations and all its query times go through the
# model in a single call (no rollout). `jax.vmap` maps it over the episodes.

# %%
model = DMBN(model_config)
m = len(specs)


def query(obs_i, obs_t_i, mask_i, w_i, t_query):
    """One trajectory: obs_i name -> [N, *shape], obs_t_i [N], mask_i name -> [N], t_query [Q]."""
    add = lambda x: x[None]  # noqa: E731  (the model takes a batch axis)
    out = model.apply(
        {"params": params},
        jax.tree.map(add, obs_i),
        obs_t_i[None],
        jax.tree.map(add, mask_i),
        w_i[None],
        jnp.full((1, m), 1.0 / m),
        t_query[None],
    )
    return {n: (mean[0], std[0]) for n, (mean, std) in out.items()}


batched_query = jax.jit(jax.vmap(query))
w = jnp.broadcast_to(jnp.asarray(availability), (ev.num_episodes, m))
pred = jax.device_get(batched_query(obs, jnp.asarray(obs_t), obs_mask, w, jnp.asarray(t)))
pred_joint = np.asarray(from_model_units("joint", specs, pred["joint"][0]))  # raw units
pred_image = np.asarray(pred["image"][0])  # [S, T, H, W, 3] in [0, 1]
print({n: mean.shape for n, (mean, _) in pred.items()})

# The library call the experiments use gives the same trajectories.
same = predict_batch(params, config, observations, availability, t)
np.testing.assert_allclose(same["joint"][0], pred_joint, rtol=1e-4, atol=1e-5)
np.testing.assert_allclose(same["image"][0], pred_image, rtol=1e-4, atol=1e-5)

# %% [markdown]
# ## Errors over the whole episodes

# %%
mask = ev.mask
image_mse = metrics.episode_means(metrics.image_mse(pred_image, ev.data.arrays["image"]), mask)
joint_mse = metrics.episode_means(metrics.vector_mse(pred_joint, ev.data.arrays["joint"]), mask)
for i, (a, e_img, e_jnt) in enumerate(zip(ev.actions, image_mse, joint_mse, strict=True)):
    print(f"episode {EPISODES[i]} ({a}): image MSE {e_img:.4g} (per pixel value, [0, 1]), ", end="")
    print(f"joint MSE {e_jnt:.4g} (rad^2)")

# %% [markdown]
# ## Joint trajectories: predicted vs true

# %%
labels = vector_labels("joint", pred_joint.shape[-1])
with style():
    fig, axes = plt.subplots(ev.num_episodes, 7, figsize=(14, 1.9 * ev.num_episodes), squeeze=False)
    for i in range(ev.num_episodes):
        n = lengths[i]
        for j, ax in enumerate(axes[i]):
            ax.plot(ev.data.arrays["joint"][i, :n, j], color="k", label="true")
            ax.plot(pred_joint[i, :n, j], color="tab:blue", linestyle="--", label="predicted")
            ax.axvline(ev.cond[i], color="tab:gray", linestyle=":", label="observed image")
            ax.set_title(labels[j] if i == 0 else "")
            ax.set_xlabel("time step" if i == ev.num_episodes - 1 else "")
        axes[i, 0].set_ylabel(f"{ev.actions[i]} {EPISODES[i]}")
    axes[0, 0].legend(frameon=False, fontsize=6)
    fig.tight_layout()
with atomic_path(OUT / "joints.png") as tmp:  # no half-written file if interrupted
    fig.savefig(tmp, dpi=120)
plt.show()

# %% [markdown]
# ## Frames: imagined (top) vs true (bottom)

# %%
steps = np.unique(np.linspace(0, lengths[0] - 1, 8).round().astype(int))
with style():
    fig, axes = plt.subplots(2, len(steps), figsize=(1.4 * len(steps), 3), squeeze=False)
    for j, s in enumerate(steps):
        axes[0, j].imshow(np.clip(pred_image[0, s], 0, 1))
        axes[1, j].imshow(ev.data.arrays["image"][0, s])
        axes[0, j].set_title(f"t={s}")
        for ax in axes[:, j]:
            ax.axis("off")
    fig.tight_layout()
with atomic_path(OUT / "frames.png") as tmp:  # no half-written file if interrupted
    fig.savefig(tmp, dpi=120)
plt.show()

# %% [markdown]
# ## Animated GIF of the first episode: imagined | true


# %%
def gif_frames(pred_images, true_images, scale=4):
    """uint8 frames [T, H*scale, 2*W*scale + gap, 3]: prediction left, truth right."""
    pred_u8 = np.round(np.clip(pred_images, 0, 1) * 255).astype(np.uint8)
    gap = np.full((*true_images.shape[:2], 2, 3), 255, np.uint8)
    both = np.concatenate([pred_u8, gap, true_images], axis=2)
    return both.repeat(scale, axis=1).repeat(scale, axis=2)


frames = gif_frames(
    pred_image[0, : lengths[0]], np.asarray(ev.data.arrays["image"][0, : lengths[0]])
)
gif_path = OUT / "imagined_vs_true.gif"
with atomic_path(gif_path) as tmp:
    imageio.mimsave(tmp, list(frames), duration=0.1, loop=0)
print(f"wrote {gif_path} ({len(frames)} frames)")
