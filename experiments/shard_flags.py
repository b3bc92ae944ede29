"""The flags of the commands that run a study as shards (dmbn_jax/io/shards.py): defined once
here, so that every such command can be imported into one process (the tests do)."""

from __future__ import annotations

from absl import flags

from dmbn_jax.io import shards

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
