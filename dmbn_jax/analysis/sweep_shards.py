"""What the sweeps run as shards (dmbn_jax/io/shards.py) share: the hash of a sweep's config
that every shard spec carries, running a part of a sweep's shards and merging the finished ones.

A sweep module (missing_modality, horizon, long_term, ablation) gives the same four functions:
``prepare(...) -> plan`` (checked before any work; ``plan.root`` holds ``shards/``),
``study_shards(plan)``, ``run_shards(plan, index, count)`` and ``merge(plan, out) -> (summary
Markdown, missing shard names)``; a one-process run is every shard, then the merge (the
commands' shard flags).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import ml_collections

from dmbn_jax.data import Dataset
from dmbn_jax.io import shards


def fingerprint(
    configs: Mapping[str, ml_collections.ConfigDict], dataset: Dataset, **extra: Any
) -> str:
    """A short hash of what a sweep's rows depend on but its shard names do not say: the runs'
    configs (without the data path), the data (its episodes' actions and splits) and ``extra``
    (the evaluation options). Machine paths are left out, so that shards of machines with other
    folders merge."""
    runs = {k: c.to_dict() for k, c in configs.items()}
    for c in runs.values():
        c["data"].pop("source", None)
    data = {
        "actions": list(dataset.actions),
        "splits": {k: list(v) for k, v in dataset.splits.items()},
    }
    return shards.fingerprint({"configs": runs, "data": data, **extra})


def run_part(
    root, study: Sequence[shards.Shard], worker: Callable, index: int = 0, count: int = 1
) -> dict[str, str]:
    """Run the index-th of count parts of a sweep's shards ``study`` with ``worker`` (files
    under <root>/shards; finished ones are skipped)."""
    return shards.run_shards(root, shards.part(study, index, count), worker)


def merge(
    root, study: Sequence[shards.Shard], compose: Callable[[dict, list[str]], str]
) -> tuple[str, list[str]]:
    """(summary Markdown, names of the missing shards): ``compose(results, missing)`` of the
    finished shard files of ``study`` (results: shard name -> its result)."""
    found, missing = shards.read_shards(root, study)
    return compose({name: data["result"] for name, data in found.items()}, missing), missing
