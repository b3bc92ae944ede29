"""The quickstart figure of a DMBN training workdir (dmbn_jax/figures/quickstart.py):
a held-out episode conditioned on one image before contact, predicted vs true.

python -m experiments.quickstart_figure --workdir=runs/quickstart [--out=...] [--split=val] \
    [--episode=0]

The training command writes it at the end of a run with config.figure.enabled; this redraws it
from the best checkpoint, on the run's dataset (experiments/datasets.py).
"""

from absl import app, flags

from dmbn_jax.figures.quickstart import write_quickstart_figure
from dmbn_jax.inference import restore
from experiments import console, datasets, entry

_WORKDIR = flags.DEFINE_string(
    "workdir", None, "A DMBN training workdir (required).", required=True
)
_OUT = flags.DEFINE_string("out", "", "Output PNG (default <workdir>/quickstart.png).")
_SPLIT = flags.DEFINE_string("split", "", "Split (default: config.figure.split).")
_EPISODE = flags.DEFINE_integer(
    "episode", None, "Episode position within the split (default: config.figure.episode, 0)."
)
app.call_after_init(console.setup)  # orbax's INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config, params = restore(_WORKDIR.value)
    dataset = datasets.run_dataset(_WORKDIR.value)  # the one it trained on
    path = write_quickstart_figure(
        _WORKDIR.value,
        dataset,
        _OUT.value or None,
        params=params,
        config=config,
        split=_SPLIT.value or None,
        episode=_EPISODE.value,
        overwrite=True,
    )
    print(path)


if __name__ == "__main__":
    entry.run(main)
