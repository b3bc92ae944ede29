"""The gate of the mirror study: a model is asked what it imagines of ANOTHER agent only after it
has shown, on its OWN test episodes conditioned as in the study (one image just before contact,
w_joint = 0), that it imagines its own actions:

- the image judge (nearest training trajectory) names the action in >= GATE['action'] of them,
  and the action with the angle within GATE_ANGLE_TOLERANCE in >= GATE['angle'];
- executed on our robot, the imagined joints perform that action in >= GATE['executed']
  (image + joint model; a model without joints has no such criterion), the hand commanded by
  the study's stated rule (execution.HandRule, written in every gate row);
- the predictions are informative (execution.informative: nearer their nearest training trajectory
  than (1 - UNINFORMATIVE_MARGIN) x the training-mean prediction's) in >= GATE['informative'].

A seed that fails counts in Table 1 as "not answerable", never as success or fail.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from dmbn_jax.mirror import execution
from dmbn_jax.mirror.execution import Executed, Library

GATE = {"action": 0.9, "angle": 0.8, "executed": 0.8, "informative": 0.9}  # fractions of episodes
GATE_ANGLE_TOLERANCE = math.radians(30)
PASSED, FAILED, BASELINE = "passed", "failed", "not gated (baseline)"

GATE_RULES = {
    "action_min_fraction": GATE["action"],
    "angle_min_fraction": GATE["angle"],
    "angle_tolerance_deg": math.degrees(GATE_ANGLE_TOLERANCE),
    "executed_action_min_fraction": GATE["executed"],
    "informative_min_fraction": GATE["informative"],
    "episodes": "the model's own test episodes, conditioned on the image before contact alone",
}


def gate_episodes(
    true_actions: Sequence[str],
    true_thetas: np.ndarray,
    nearest: np.ndarray,
    distances: np.ndarray,
    mean_distances: np.ndarray,
    lib: Library,
    executed: Sequence[Executed] | None,
    retrieved: Sequence[Executed] | None = None,
) -> list[dict]:
    """The gate's verdict on each of N test episodes (the arguments as `gate_row`'s): what the
    image judge and the executed joints make of its prediction, beside the truth, so a failed
    gate shows which actions and angles the model does not know. retrieved: the executed joints
    of the training trajectories the image judge retrieved (the retrieval baseline), if any."""
    if not len(true_actions):
        raise ValueError("the gate needs at least one test episode")
    informative = execution.informative(distances, mean_distances)
    out = []
    for i, (a, t) in enumerate(zip(true_actions, true_thetas, strict=True)):
        r = lib.response(int(nearest[i]))
        action = r.action == a
        row = {
            "episode": i,
            "action": a,
            "theta_deg": round(math.degrees(float(t)), 1),
            "image_response": str(r),
            "action_right": bool(action),
            "angle_right": bool(
                action and float(execution.angle_between(r.theta, t)) <= GATE_ANGLE_TOLERANCE
            ),
            "distance": float(distances[i]),
            "mean_distance": float(mean_distances[i]),
            "informative": bool(informative[i]),
        }
        if executed is not None:
            row["executed_response"] = str(executed[i].response or "none")
            row["executed_right"] = performs(executed[i], a)
        if retrieved is not None:
            row["retrieved_executed_response"] = str(retrieved[i].response or "none")
            row["retrieved_executed_right"] = performs(retrieved[i], a)
        out.append(row)
    return out


def performs(e: Executed, action: str) -> bool:
    """Whether an execution performs `action` (of any agent: our repertoire's equivalent)."""
    return e.response is not None and e.response.action == execution.repertoire_action(action)


def gate_row(
    label: str,
    seed,
    true_actions: Sequence[str],
    true_thetas: np.ndarray,
    nearest: np.ndarray,
    distances: np.ndarray,
    mean_distances: np.ndarray,
    lib: Library,
    executed: Sequence[Executed] | None,
    episodes: Sequence[dict] | None = None,
    hand: str | None = None,
    split: str = "test",
) -> dict:
    """The gate of one model and seed on N test episodes: true_actions / true_thetas (rad, our
    frame) of the episodes; nearest (library positions) and distances of its predictions;
    mean_distances: the training-mean prediction's nearest distances for the same episodes;
    executed: its executed imagined joints (None: a model without joints); episodes: their
    `gate_episodes` rows, if already made; hand: the executions' hand rule, as stated
    (execution.HandRule; None: none executed); split: the episodes' (a row of another split
    than test counts '<split>_episodes': it is no gate of the study)."""
    if episodes is None:
        episodes = gate_episodes(
            true_actions, true_thetas, nearest, distances, mean_distances, lib, executed
        )
    n = len(episodes)
    counts = {
        "action": sum(e["action_right"] for e in episodes),
        "angle": sum(e["angle_right"] for e in episodes),
        "informative": sum(e["informative"] for e in episodes),
    }
    if executed is not None:
        counts["executed"] = sum(e["executed_right"] for e in episodes)
    failed = [k for k, c in counts.items() if c < GATE[k] * n - 1e-9]
    retrieved = [e["retrieved_executed_right"] for e in episodes if "retrieved_executed_right" in e]
    return {
        "model": label,
        "seed": seed,
        f"{split}_episodes": n,
        "action_right": counts["action"],
        "angle_within_30deg": counts["angle"],
        "executed_action_right": counts.get("executed", "-"),
        # not a criterion: the same judge on the retrieved training trajectories' joints
        "retrieved_joints_executed_right": sum(retrieved) if retrieved else "-",
        "hand_rule": hand or "-",
        "informative": counts["informative"],
        "gate": FAILED if failed else PASSED,
        "failed_on": ", ".join(failed) if failed else "-",
    }


def gate_curve_row(step: int, row: dict) -> dict:
    """A gate row as a point of the gate's curve (own-action recognition against training
    steps)."""
    n = row["test_episodes"]
    out = {"step": int(step), "model": row["model"], "seed": row["seed"]}
    keys = ("action_right", "angle_within_30deg", "executed_action_right", "informative",
            "retrieved_joints_executed_right")  # fmt: skip
    for key in keys:
        v = row.get(key, "-")
        out[key] = v if v == "-" else f"{v}/{n}"
    out["hand_rule"] = row.get("hand_rule", "-")
    out["gate"] = row["gate"]
    return out
