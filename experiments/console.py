"""What the commands print: the project's INFO lines as plain text on stderr, other libraries'
INFO hidden (orbax logs every checkpoint save at INFO), and the summary of a training run.

Every entry point registers ``app.call_after_init(console.setup)`` beside its flags, so the
set-up runs after flag parsing and before ``main``. ``--verbosity=N`` keeps absl's own output
(every library's records, with absl's prefixes) for debugging.
"""

from __future__ import annotations

import logging
import os
import pathlib
from collections.abc import Mapping

from absl import flags
from absl import logging as absl_logging

from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.logging import JSONL_NAME, TENSORBOARD_DIR
from experiments import entry

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
PROJECT_DIRS = tuple(f"{REPO_ROOT / name}{os.sep}" for name in ("dmbn_jax", "envs", "experiments"))


class ProjectInfoOnly(logging.Filter):
    """Keeps warnings and errors of everyone, INFO and below only from the project's files.
    Other libraries' errors with a traceback (orbax logs each of its threads' failures so, and
    raises the error in the main thread too, which the command reports in one line) are kept
    only with --traceback / $DMBN_DEBUG."""

    def filter(self, record: logging.LogRecord) -> bool:
        ours = record.pathname.startswith(PROJECT_DIRS)
        if not ours and record.exc_info and not entry.show_traceback():
            return False
        return record.levelno >= logging.WARNING or ours


class PlainFormatter(logging.Formatter):
    """'message' for INFO, 'WARNING: message' above it (no absl prefix)."""

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if record.levelno >= logging.WARNING:
            text = f"{record.levelname}: {text}"
        if record.exc_info:
            text += "\n" + self.formatException(record.exc_info)
        return text


def setup() -> None:
    """Plain project INFO lines on stderr, other libraries' INFO hidden (see module doc)."""
    if "verbosity" in flags.FLAGS and flags.FLAGS["verbosity"].present:
        return
    absl_logging.set_verbosity(absl_logging.INFO)
    handler = absl_logging.get_absl_handler()
    handler.setFormatter(PlainFormatter())
    if not any(isinstance(f, ProjectInfoOnly) for f in handler.filters):
        handler.addFilter(ProjectInfoOnly())


def _steps(directory: pathlib.Path) -> list[int]:
    if not directory.is_dir():
        return []
    return sorted(int(p.name) for p in directory.iterdir() if p.name.isdigit())


def train_summary(
    workdir: str | os.PathLike,
    eval_metrics: Mapping[str, float] | None,
    seconds: float,
    figure: str | os.PathLike | None = None,
    baselines: str | None = None,
    config=None,
) -> str:
    """The end-of-run lines of experiments.train: time, validation loss, the whole-trajectory
    validation errors beside the retrieval baselines (``baselines``, a Markdown table, with
    ``config`` naming the split), and where each output is (checkpoints, best parameters,
    figure, metrics, TensorBoard and how to view it)."""
    workdir = pathlib.Path(workdir)
    latest, best = _steps(workdir / ckpt_lib.CHECKPOINT_DIR), _steps(workdir / ckpt_lib.BEST_DIR)
    head = f"finished in {seconds:.1f} s"
    if latest:
        head += f" at step {latest[-1]}"
    if eval_metrics and "loss" in eval_metrics:
        head += f", validation loss {eval_metrics['loss']:.6g}"
    steps = ", ".join(str(s) for s in latest) or "none"
    rows = [("checkpoints", f"{workdir / ckpt_lib.CHECKPOINT_DIR} (steps {steps})")]
    if best:
        rows.append(("best params", f"{workdir / ckpt_lib.BEST_DIR} (step {best[-1]})"))
    if figure is not None and pathlib.Path(figure).is_file():
        rows.append(("figure", str(figure)))
    rows.append(("metrics", str(workdir / JSONL_NAME)))
    if (workdir / TENSORBOARD_DIR).is_dir():
        rows.append(("tensorboard", str(workdir / TENSORBOARD_DIR)))
        rows.append(("view with", f"tensorboard --logdir {workdir}  (pip install -e '.[viz]')"))
    width = max(len(name) for name, _ in rows)
    lines = [head]
    if baselines:
        split = "validation" if config is None else f"validation ({config.data.eval_split})"
        lines += [f"{split}, whole trajectories (MSE) vs retrieval:", baselines]
    lines += [f"outputs in {workdir}:"] + [f"  {n:<{width}}  {v}" for n, v in rows]
    return "\n".join(lines)
