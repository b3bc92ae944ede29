"""Convert a DMBN training workdir's checkpoints to the other optimizer layout, so that the run
resumes with config.train.flat_optimizer switched (Adam's moments raveled into one vector, or
back into trees: dmbn_jax/training/dmbn/optimizer_layout.py; exact, and undone bit for bit by
converting back).

python -m experiments.convert_checkpoint --workdir=runs/dmbn --flat_optimizer=true \
    [--out=runs/dmbn_flat [--overwrite]]

Without --out the workdir itself is converted (built aside, then swapped in); with it, the
converted run goes to --out and --workdir is left as it is. Every checkpoint step is converted,
the best parameters, metrics and logs are copied, and config.json gets the new
train.flat_optimizer; resume it with a config that sets the same value (docs/results/
flat_optimizer.md).
"""

from absl import app, flags

from dmbn_jax.training.dmbn import optimizer_layout
from experiments import console, entry

_WORKDIR = flags.DEFINE_string("workdir", None, "Training workdir to convert (required).")
_FLAT = flags.DEFINE_bool(
    "flat_optimizer",
    None,
    "The layout to convert to: true = flat (train.flat_optimizer=True, one vector per Adam "
    "moment), false = tree (the default layout) (required).",
)
_OUT = flags.DEFINE_string(
    "out", None, "New workdir for the converted run (default: convert --workdir in place)."
)
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace an existing --out.")
flags.mark_flags_as_required(["workdir", "flat_optimizer"])
app.call_after_init(console.setup)  # plain log lines; orbax's INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    try:
        done = optimizer_layout.convert_workdir(
            _WORKDIR.value, _FLAT.value, _OUT.value, overwrite=_OVERWRITE.value
        )
    except FileExistsError as err:  # the library names its argument; a user passes the flag
        raise FileExistsError(str(err).replace("overwrite=True", "--overwrite")) from None
    layout = optimizer_layout.LAYOUTS[done.flat]
    steps = ", ".join(map(str, done.steps))
    best = "no best step" if done.best_step is None else f"best step {done.best_step}"
    print(
        f"convert_checkpoint: {done.workdir} -> {done.out}: steps {steps} in the {layout} layout "
        f"({best} copied); resume it with train.flat_optimizer={done.flat}"
    )
    for problem in done.skipped:
        print(f"convert_checkpoint: not converted (unreadable): {problem}")


if __name__ == "__main__":
    entry.run(main)
