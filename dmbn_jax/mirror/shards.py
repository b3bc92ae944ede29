"""The mirror study as shards (dmbn_jax/io/shards.py): one per model kind and seed, plus one
for the training-mean baseline, of one source of the robot's own experience (SOURCES: the
twin's collection, or the published data; a shard's name starts with its source). A shard of a
model trains its run, gates and judges it on the machine it runs on and keeps its rows
(mirror_study.judge_unit); `compose` makes the study's tables from any set of them, the same
tables the study writes in one process."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence

import ml_collections

from dmbn_jax.analysis.results import ResultsDir
from dmbn_jax.io.shards import Shard
from dmbn_jax.mirror import study as mirror_study
from dmbn_jax.mirror.execution import HandRule
from dmbn_jax.mirror.hand_choice import HandChoice

SOURCES = ("twin", "published")  # the twin's own collection; the published data (data2020)
BASELINE = "mean"
STUDY_KEYS = ("collect", "models", "scenarios", "physics")  # what a shard's result depends on


def check_source(source: str) -> str:
    if source not in SOURCES:
        raise ValueError(f"unknown mirror source {source!r}; use one of {SOURCES}")
    return source


def fingerprint(config: ml_collections.ConfigDict, source: str = "twin") -> str:
    """A short hash of the parts of a mirror config every shard's result depends on (not the
    seeds, not the figures) and of its source: shard files of another config or source are
    refused, never merged. (The twin's hash is the one from before there were sources, so its
    shard files stay valid; likewise the default hand rule adds nothing.)"""
    parts = {k: config[k].to_dict() if hasattr(config[k], "to_dict") else config[k]
             for k in STUDY_KEYS}  # fmt: skip
    if check_source(source) != "twin":
        parts["source"] = source
    choice = HandChoice.of(config.get("execution"))
    if choice is not None:
        parts["execution"] = choice.to_dict()
    elif not (hand := HandRule.of(config.get("execution"))).is_default:
        parts["execution"] = hand.to_dict()
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def shard_name(kind: str, seed: int | None, source: str = "twin") -> str:
    return f"{source}-{kind}" if seed is None else f"{source}-{kind}-seed{seed}"


def study_shards(
    config: ml_collections.ConfigDict,
    kinds: Sequence[str],
    seeds: Sequence[int],
    source: str = "twin",
) -> list[Shard]:
    """The baseline's shard, then kinds x seeds (seed-major, so that a part of the shards of
    several processes trains both kinds of the first seeds first)."""
    key = fingerprint(config, source)
    out = [Shard(shard_name(BASELINE, None, source), {"kind": BASELINE, "source": source,
                                                      "config": key})]  # fmt: skip
    for seed in seeds:
        for kind in kinds:
            spec = {"kind": kind, "seed": int(seed), "source": source, "config": key}
            out.append(Shard(shard_name(kind, seed, source), spec))
    return out


def compose(results: Mapping[str, Mapping], out: ResultsDir) -> str:
    """The study's tables (mirror_study.compose) from shard results (name -> the result of a
    shard file); returns the Table 1 Markdown."""
    units = [r for r in results.values() if r.get("rows")]
    if not units:
        raise ValueError("no finished shard with rows to merge")
    return mirror_study.compose(units, out)
