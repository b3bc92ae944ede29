"""Summary statistics of a dataset, and a printable table of them."""

from __future__ import annotations

from typing import Any

import numpy as np

from dmbn_jax.data.reader import Dataset


def disk_bytes(ds: Dataset) -> int:
    """Total size of all files under the dataset directory."""
    return sum(p.stat().st_size for p in ds.path.rglob("*") if p.is_file())


def summarize(ds: Dataset) -> dict[str, Any]:
    """Counts and length statistics per action and per split."""
    lengths, actions = ds.lengths, np.array(ds.actions)
    per_action = {}
    for action in sorted(set(ds.actions)):
        ls = lengths[actions == action]
        per_action[action] = {
            "episodes": int(ls.size),
            "min": int(ls.min()),
            "mean": float(ls.mean()),
            "max": int(ls.max()),
        }
    per_split = {}
    for name, idx in ds.splits.items():
        counts = {a: int(np.sum(actions[idx] == a)) for a in per_action} if idx else {}
        per_split[name] = {"episodes": len(idx), "per_action": counts}
    return {
        "episodes": ds.num_episodes,
        "steps": int(lengths.sum()),
        "length": {
            "min": int(lengths.min()),
            "mean": float(lengths.mean()),
            "max": int(lengths.max()),
        },
        "per_action": per_action,
        "per_split": per_split,
        "disk_bytes": disk_bytes(ds),
    }


def format_summary(ds: Dataset) -> str:
    """Plain-text table: episodes and lengths per action, episodes per split, size on disk."""
    s = summarize(ds)
    lines = [
        f"dataset {ds.path}: {s['episodes']} episodes, {s['steps']} steps, "
        f"{s['disk_bytes'] / 2**20:.1f} MiB on disk",
        f"{'action':<12}{'episodes':>10}{'min T':>8}{'mean T':>9}{'max T':>8}",
    ]
    rows = list(s["per_action"].items()) + [("all", {"episodes": s["episodes"], **s["length"]})]
    for action, r in rows:
        lines.append(f"{action:<12}{r['episodes']:>10}{r['min']:>8}{r['mean']:>9.1f}{r['max']:>8}")
    actions = list(s["per_action"])
    lines.append(f"{'split':<12}{'episodes':>10}" + "".join(f"{a:>10}" for a in actions))
    for name, r in s["per_split"].items():
        counts = "".join(f"{r['per_action'].get(a, 0):>10}" for a in actions)
        lines.append(f"{name:<12}{r['episodes']:>10}{counts}")
    return "\n".join(lines)
