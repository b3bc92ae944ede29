"""Collects a simulated push/grasp dataset into <workdir>/dataset.

python -m experiments.collect --config=experiments/configs/collect.py --workdir=runs/data \
    --config.num_episodes=100 --config.variant=default [--resume | --overwrite]
"""

from absl import app, flags

from experiments import console, entry, runtime_flags

# First, before the config flag loads configs/collect.py (which imports the simulator): picks
# MuJoCo's GL backend; a bad MUJOCO_GL is one line.
collect = entry.simulator_or_exit()
_CONFIG = runtime_flags.define_config_flag(
    "config",
    str(runtime_flags.CONFIGS / "collect.py"),
    "Collection config (default experiments/configs/collect.py); override fields with "
    "--config.<field>=..., e.g. --config.num_episodes=40.",
)
_WORKDIR = flags.DEFINE_string(
    "workdir", None, "Output directory: <workdir>/dataset, summary.json (required).", required=True
)
_RESUME = flags.DEFINE_bool("resume", False, "keep the episodes on disk and continue")
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "replace an existing dataset in workdir")
_PROGRESS = flags.DEFINE_bool("progress", True, "show a progress bar")
_ALLOW_EMPTY = flags.DEFINE_bool(
    "allow_empty_splits", False, "collect even if a split with a positive fraction gets no episode"
)
_CACHE = runtime_flags.define_compilation_cache_flag()
app.call_after_init(console.setup)  # plain log lines; other libraries' INFO hidden


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    collect.validate_config(_CONFIG.value)  # bad input: an error before any work
    collect.check_workdir(_WORKDIR.value, _RESUME.value, _OVERWRITE.value)
    problem = collect.empty_split_message(_CONFIG.value)
    if problem and not _ALLOW_EMPTY.value:
        raise ValueError(f"{problem} (--allow_empty_splits collects anyway)")
    _CACHE()  # MJX compiles for ~30 s on a GPU: a later run with the same shapes skips it
    summary = collect.collect_dataset(
        _CONFIG.value,
        _WORKDIR.value,
        resume=_RESUME.value,
        overwrite=_OVERWRITE.value,
        progress=_PROGRESS.value,
    )
    print(collect.format_collection(summary))
    t = summary["timings"]
    print(
        f"{summary['new_episodes']} new episodes ({summary['physics']} physics) in "
        f"{t['total_s']:.1f} s: physics {t['physics_s']:.1f} s, render {t['render_s']:.1f} s, "
        f"write {t['write_s']:.1f} s; dataset in {_WORKDIR.value}/{collect.DATASET_DIR}"
    )


if __name__ == "__main__":
    entry.run(main)
