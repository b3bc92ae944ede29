"""What the sweeps run as shards (dmbn_jax/io/shards.py) share: the hash of a sweep's config
that every shard spec carries.

A sweep module (missing_modality, horizon, long_term, ablation) gives the same four functions:
``prepare(...) -> plan`` (checked before any work; ``plan.root`` holds ``shards/``),
``study_shards(plan)``, ``run_shards(plan, index, count)`` and ``merge(plan, out) -> (summary
Markdown, missing shard names)``; the one-process run is every shard, then the merge.
"""

from __future__ import annotations

from collections.abc import Mapping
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
