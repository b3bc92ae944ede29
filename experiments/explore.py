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
# The same file is a notebook (`experiments/explore.ipynb`, plots inline) and a command
# (`python -m experiments.explore --workdir=runs/quickstart`, figures written to files; `--help`
# lists the flags). Its parameters are the variables of the next cell: in the notebook, edit
# them there; as a command, the flags of the same names (lower case) set them, with the same
# defaults, and its errors are one `error:` line as every command's (`--traceback` for the
# trace).
#
# This file is the only source in git; the notebook `experiments/explore.ipynb` is generated
# from it with `jupytext --to ipynb experiments/explore.py` (with jupytext installed, Jupyter
# also opens this file as a notebook directly).

# %%
import pathlib
import runpy
import sys

WORKDIR = "runs/quickstart"  # a DMBN run (experiments.train)
DATA = ""  # dataset directory ("": the one the run trained on)
SPLIT = "test"  # the split to look at
EPISODES = "0,1"  # positions in the split, comma separated
OUT = ""  # where figures and the GIF go ("": <WORKDIR>/explore)
FPS = 10.0  # frames per second of the GIF
HELP = {
    "WORKDIR": "A DMBN training workdir from experiments.train.",
    "DATA": "Dataset directory (default: the one the run trained on).",
    "SPLIT": "The split to look at.",
    "EPISODES": "Positions in the split, comma separated.",
    "OUT": "Folder for the figures and the GIF (default: <workdir>/explore).",
    "FPS": "Frames per second of the GIF.",
}


def in_notebook() -> bool:
    """Whether this runs in a Jupyter kernel (IPython is imported there; never imported here)."""
    ipython = sys.modules.get("IPython")
    shell = None if ipython is None else ipython.get_ipython()
    return shell is not None and "IPKernelApp" in shell.config


def explore(**parameters) -> dict:
    """This file's cells run with ``parameters`` (e.g. WORKDIR=...) in place of the defaults
    above, as the command runs them; returns their variables."""
    return runpy.run_path(__file__, init_globals={"GIVEN": parameters}, run_name="explore")


IN_NOTEBOOK = in_notebook()
if __name__ == "__main__" and not IN_NOTEBOOK:  # the command: flags set the parameters
    from absl import app, flags

    from experiments import entry

    _FLAGS = {
        name: (flags.DEFINE_float if isinstance(value, float) else flags.DEFINE_string)(
            name.lower(), value, HELP[name]
        )
        for name, value in globals().items()
        if name in HELP
    }

    def main(argv: list[str]) -> None:
        if len(argv) > 1:
            raise app.UsageError(f"unexpected arguments: {argv[1:]}")
        explore(**{name: flag.value for name, flag in _FLAGS.items()})

    entry.run(main)
globals().update(globals().get("GIVEN", {}))  # the command's values (explore() above)

# Checked before any work: a bad parameter is one error, nothing written.
WORKDIR = pathlib.Path(WORKDIR)
if not (WORKDIR / "config.json").is_file():
    raise FileNotFoundError(
        f"WORKDIR (--workdir) {WORKDIR} is not a training workdir (no config.json)"
    )
if FPS <= 0:
    raise ValueError(f"FPS (--fps) must be > 0, got {FPS}")
try:
    EPISODES = [int(e) for e in str(EPISODES).split(",") if e.strip()]
except ValueError:
    raise ValueError(
        f"EPISODES (--episodes) must be comma-separated integers, got {EPISODES!r}"
    ) from None
OUT = pathlib.Path(OUT or WORKDIR / "explore")

# %%
import jax  # noqa: E402  (after the flags: --help needs nothing heavy)
import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

if not IN_NOTEBOOK:
    matplotlib.use("Agg")  # a command writes files; the notebook shows its plots inline
import matplotlib.pyplot as plt  # noqa: E402

from dmbn_jax.analysis import metrics  # noqa: E402
from dmbn_jax.analysis.eval_sets import load_eval_set  # noqa: E402
from dmbn_jax.data import load_dataset  # noqa: E402
from dmbn_jax.figures.plots import (  # noqa: E402
    OBSERVED_COLOR,
    PRED_COLOR,
    TRUE_COLOR,
    style,
    vector_labels,
)
from dmbn_jax.inference import pack_observations, predict_batch, restore  # noqa: E402
from dmbn_jax.io.atomic import atomic_path  # noqa: E402
from dmbn_jax.model import DMBN, DMBNConfig, from_model_units  # noqa: E402
from experiments import datasets  # noqa: E402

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
dataset = load_dataset(DATA) if DATA else datasets.run_dataset(WORKDIR)  # the one it trained on
ev = load_eval_set(dataset, SPLIT, specs, config.eval).take(EPISODES)
OUT.mkdir(parents=True, exist_ok=True)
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
    print(f"joint MSE {e_jnt:.4g} (rad\u00b2; hand opening included)")

# %% [markdown]
# ## Joint trajectories: predicted vs true

# %%
labels = vector_labels("joint", pred_joint.shape[-1])
with style():
    fig, axes = plt.subplots(ev.num_episodes, 7, figsize=(14, 2.1 * ev.num_episodes), squeeze=False)
    for i in range(ev.num_episodes):
        n = lengths[i]
        for j, ax in enumerate(axes[i]):
            ax.plot(ev.data.arrays["joint"][i, :n, j], color=TRUE_COLOR, label="true")
            ax.plot(pred_joint[i, :n, j], color=PRED_COLOR, linestyle="--", label="predicted")
            ax.axvline(ev.cond[i], color=OBSERVED_COLOR, linestyle=":", label="observed image")
            ax.set_title(labels[j] if i == 0 else "", fontsize=8)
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
# Pillow's GIF `duration` is milliseconds per frame (GIFs store hundredths of a second);
# identical consecutive frames are merged into one with their durations added.
first, *rest = (Image.fromarray(f) for f in frames)
with atomic_path(gif_path) as tmp:  # no half-written file if interrupted
    first.save(tmp, save_all=True, append_images=rest, duration=round(1000 / FPS), loop=0)
print(f"wrote {gif_path} ({len(frames)} frames at {FPS:g} fps)")
if IN_NOTEBOOK:
    from IPython.display import Image as ShowImage
    from IPython.display import display

    display(ShowImage(filename=str(gif_path)))
