"""The executor's hand rule chosen per model and seed on its own validation episodes.

A config's ``execution.hand = 'val'`` asks for it: before a model's gate is read, its imagined
joints of the val episodes are executed under every candidate rule ('reference', then 'gripper'
at each of ``execution.candidates``), beside the episodes' own recorded joints, and CHOICE_RULE
picks one; the gate and every judged execution of that model then use it. Test is never read
to choose. experiments/mirror_hand_rule.py makes the same choice for a study's seeds together.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from dmbn_jax.mirror import gate as mirror_gate
from dmbn_jax.mirror.execution import Executor, HandRule

MODE = "val"  # config.execution.hand asking for the choice (the split it is made on)
DEFAULT_CANDIDATES = (0.1, 0.25, 0.5, 0.75)  # the gripper thresholds tried beside 'reference'
CHOICE_RULE = (
    "the most imagined joints executed right (summed over the seeds) among the rules under "
    "which the recorded joints execute right at least as often as under 'reference'; ties: "
    "'reference', then the threshold nearest 0.5, then the lower"
)


def candidate_rules(thresholds: Iterable[float]) -> tuple[HandRule, ...]:
    """'reference', then 'gripper' at each threshold; ValueError for none, a repeated or a bad
    one."""
    values = [float(t) for t in thresholds]
    if not values or len(set(values)) != len(values):
        raise ValueError(f"gripper thresholds must be distinct numbers, got {values}")
    return (HandRule(),) + tuple(HandRule("gripper", t) for t in values)


@dataclasses.dataclass(frozen=True)
class HandChoice:
    """The rule is chosen per model and seed among `candidates` on its own `split` episodes."""

    candidates: tuple[HandRule, ...]
    split: str = MODE

    @classmethod
    def of(cls, execution: Mapping[str, Any] | None) -> HandChoice | None:
        """The choice a mirror config's `execution` asks for (hand == 'val'), else None."""
        e = dict(execution or {})
        if e.get("hand") != MODE:
            return None
        text = e.get("candidates", ",".join(str(t) for t in DEFAULT_CANDIDATES))
        try:
            values = [float(t) for t in str(text).split(",") if t.strip()]
            return cls(candidate_rules(values))
        except ValueError as err:
            raise ValueError(f"candidates {text!r}: {err}") from None

    def __str__(self) -> str:
        names = ", ".join(str(r) for r in self.candidates)
        return f"chosen per model and seed on its {self.split} episodes among {names}"

    def to_dict(self) -> dict[str, Any]:
        thresholds = [r.threshold for r in self.candidates if not r.is_default]
        return {"hand": self.split, "candidates": thresholds}


def count_row(
    executor: Executor,
    rule: HandRule,
    joints: Mapping[str, np.ndarray],
    actions: Sequence[str],
) -> dict[str, int]:
    """source -> how many of its episodes' joints [N, T, 7], executed under `rule`, perform
    the episode's action (mirror_gate.performs)."""
    ex = executor.with_hand(rule)
    return {
        name: sum(mirror_gate.performs(e, a) for e, a in zip(ex.run(j), actions, strict=True))
        for name, j in joints.items()
    }


def choose(rows: Sequence[Mapping], rules: Sequence[HandRule]) -> HandRule:
    """The rule CHOICE_RULE picks from count rows of one split (each with 'hand_rule' = the
    rule's str, 'imagined' and 'recorded' counts; several seeds' rows are summed)."""
    by = {str(r): r for r in rules}
    total = {name: sum(row["imagined"] for row in rows if row["hand_rule"] == name) for name in by}
    recorded = {name: min(row["recorded"] for row in rows if row["hand_rule"] == name)
                for name in by}  # fmt: skip
    floor = recorded[str(HandRule())]
    eligible = [r for r in rules if recorded[str(r)] >= floor]

    def key(r: HandRule) -> tuple:
        return (-total[str(r)], not r.is_default, abs(r.threshold - 0.5), r.threshold)

    return min(eligible, key=key)
