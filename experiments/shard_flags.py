"""The flags of the commands that run a study as shards (dmbn_jax/io/shards.py): defined once
here, so that every such command can be imported into one process (the tests do), and the one
way the sweep commands (exp_missing_modality, exp_horizon, exp_long_term, exp_ablation) act on
them (``run_sweep``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from absl import flags

from dmbn_jax.io import shards
from experiments import cli

SHARD = flags.DEFINE_string(
    "shard", None, "i/n: run every n-th shard of the study, from the i-th (default: all, 0/1)."
)
LIST = flags.DEFINE_bool("list", False, "List the study's shards and which are finished.")
MERGE = flags.DEFINE_bool(
    "merge", False, "Only compose the results from the finished shard files (run nothing)."
)


def part() -> tuple[int, int]:
    """--shard as (index, count); (0, 1) when not given."""
    return shards.parse_part(SHARD.value or "0/1")


def given() -> bool:
    return SHARD.value is not None


def print_list(root, every: list[shards.Shard]) -> None:
    found, _ = shards.read_shards(root, every)
    for s in every:
        print(f"{s.name}: {'finished' if s.name in found else 'missing'}")


def checked_part() -> tuple[int, int]:
    """--shard as (index, count), refusing --merge with --shard / --list: call it before any
    work (a bad value is then one error line)."""
    if MERGE.value and (LIST.value or given()):
        raise ValueError("--merge runs no shard: give it without --shard / --list")
    return part()


def run_sweep(command: str, sweep: Any, common: cli.Common, plan: Callable[[], Any]) -> None:
    """A sweep command's work after its flags are checked. ``sweep``: the library module
    (dmbn_jax/analysis/sweep_shards.py names its functions); ``plan()``: its checked plan (may
    resolve the data, so it is called only once the flags are checked).

    --list: the shards and their state; --shard=i/n: that part's shards, no results folder;
    --merge: the results from the finished shard files; neither: every shard here, then the
    merge (a rerun skips finished shards)."""
    index, count = checked_part()
    if LIST.value or given():
        p = plan()
        if LIST.value:
            print_list(p.root, sweep.study_shards(p))
            return
        status = sweep.run_shards(p, index, count)
        done = sum(v == "done" for v in status.values())
        print(f"{command}: {done} of {len(status)} shards run here, "
              f"{len(status) - done} skipped")  # fmt: skip
        return
    with cli.results_dir(common, sweep.NAME) as out:
        p = plan()
        if not MERGE.value:
            sweep.run_shards(p)
        table, missing = sweep.merge(p, out)
    print(table)
    if missing:
        print(f"{command}: {len(missing)} shards missing: {', '.join(missing)}")
    print(f"results in {out.final}")
