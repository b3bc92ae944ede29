"""Scenarios of the mirror experiments as data, and their simulated observations.

A scenario is (scene variant, acting agent, action, angle in the actor's frame) plus jittered
angles; `simulate` plans the actor's action (envs/actions.py), runs it with contact physics
(C MuJoCo), renders what our camera sees and finds the conditioning step: just before the ACTING
agent interacts with the object (its touch, its hand starting to close, or the object starting
to move; the observer's static hand plays no part).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np

from dmbn_jax.analysis.mirror import Response, approach_angle, expected_responses, scene_config
from dmbn_jax.training.evaluate import conditioning_step
from envs.actions import ACTIONS, validate_action
from envs.execute import object_effect
from envs.render import RenderSettings, StateRenderer
from envs.rollout import plan_episodes, rollout_c
from envs.scene import VARIANTS, build_scene, other_agent_layout

MOTION_THRESHOLD = 0.005  # m: the object has started to move (as the training evaluation's rule)
HAND_THRESHOLD = 0.005  # the actor's hand opening has started to change (ditto)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One observation case. theta: the paper's angle (rad, actor's frame); jitter: offsets
    (rad) of the extra angles; figure / row: the paper's figure label and row ('' / 0: none);
    case: Table 1 case ('' none); paper: the paper's outcome ('egocentric', 'effect-based' or
    '' when the paper shows none, e.g. our robot acting)."""

    name: str
    variant: str
    agent: str
    action: str
    theta: float
    jitter: tuple[float, ...] = ()
    figure: str = ""
    row: int = 0
    case: str = ""
    paper: str = ""

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"scenario {self.name!r}: unknown variant {self.variant!r}")
        if self.action not in ACTIONS:
            raise ValueError(f"scenario {self.name!r}: unknown action {self.action!r}")
        if self.agent == "other" and other_agent_layout(scene_config(self.variant, 64)) is None:
            raise ValueError(f"scenario {self.name!r}: variant {self.variant!r} has no other agent")
        if self.agent not in ("self", "other"):
            raise ValueError(f"scenario {self.name!r}: agent must be 'self' or 'other'")

    @property
    def thetas(self) -> tuple[float, ...]:
        """The paper's angle first, then the jittered ones."""
        return (self.theta, *(self.theta + j for j in self.jitter))


def scenarios_from_config(entries: Mapping) -> list[Scenario]:
    """Scenarios from a config section name -> {variant, agent, action, theta_deg, jitter_deg,
    figure, row, case, paper} (angles in degrees there)."""
    out = []
    for name, e in entries.items():
        out.append(
            Scenario(
                name=str(name),
                variant=str(e["variant"]),
                agent=str(e.get("agent", "other")),
                action=str(e["action"]),
                theta=math.radians(float(e["theta_deg"])),
                jitter=tuple(math.radians(float(j)) for j in e.get("jitter_deg", ())),
                figure=str(e.get("figure", "")),
                row=int(e.get("row", 0)),
                case=str(e.get("case", "")),
                paper=str(e.get("paper", "")),
            )
        )
    if not out:
        raise ValueError("no scenarios given")
    return out


@dataclasses.dataclass(frozen=True)
class Observation:
    """One simulated episode of a scenario at one angle, as our camera saw it.

    images uint8 [T, H, W, 3]; joint float32 [T, 7] (OUR robot's joints: the truth when we
    act); object_pos [T, 3]; qpos [T, nq]; cond: the conditioning step; expected: the
    egocentric and effect-based responses; observed: the actor's measured outcome in its frame
    (object_effect keys + 'approach'); actor_yaw, observer_yaw: base yaws (rad, world).
    """

    scenario: Scenario
    theta: float
    paper_angle: bool
    images: np.ndarray
    joint: np.ndarray
    object_pos: np.ndarray
    qpos: np.ndarray
    cond: int
    expected: dict[str, Response]
    observed: dict[str, float]
    actor_yaw: float
    observer_yaw: float

    @property
    def key(self) -> str:
        return f"{self.scenario.name}@{math.degrees(self.theta):.0f}"


def actor_conditioning_step(
    object_pos: np.ndarray, hand_opening: np.ndarray, touch_step: int
) -> int:
    """The step just before the actor interacts: the earliest of its touch, its hand starting
    to close and the object starting to move, minus 1 (the training evaluation's 'contact'
    rule applied to the actor, plus its touch)."""
    length = len(object_pos)
    step = conditioning_step(
        length,
        object_pos,
        hand_opening,
        rule="contact",
        threshold=MOTION_THRESHOLD,
        hand_threshold=HAND_THRESHOLD,
    )
    if touch_step >= 0:
        step = min(step, max(int(touch_step) - 1, 0))
    return int(step)


def simulate(scenarios: Sequence[Scenario], image_size: int) -> list[Observation]:
    """Every scenario at each of its angles: plan, contact physics (C MuJoCo), render at
    image_size x image_size; one scene per variant. Raises ValueError for an unreachable or
    invalid action before anything runs."""
    by_variant: dict[str, list[Scenario]] = {}
    for s in scenarios:
        by_variant.setdefault(s.variant, []).append(s)
    built = {v: build_scene(scene_config(v, image_size)) for v in by_variant}
    for v, items in by_variant.items():  # every check before any physics
        for s in items:
            for theta in s.thetas:
                validate_action(s.action, theta, s.agent, built[v][1])
    out = []
    for v, items in by_variant.items():
        model, info = built[v]
        with StateRenderer(model, info.camera, RenderSettings(image_size, image_size)) as r:
            for s in items:
                thetas = np.array(s.thetas)
                specs = plan_episodes(model, info, [s.action] * len(thetas), thetas, s.agent)
                traj = rollout_c(model, info, specs)
                for b, theta in enumerate(thetas):
                    out.append(_observation(s, float(theta), b == 0, traj, b, info, r))
    return out


def _observation(s: Scenario, theta: float, paper: bool, traj, b: int, info, renderer):
    actor = info.agents[s.agent]
    observer = info.agents["self"]
    if s.agent == "self":
        hand, tcp = traj["joint"][b][:, -1], traj["ee_pose"][b][:, :3]
    else:
        hand, tcp = traj["other_joint"][b][:, -1], traj["other_ee_pose"][b][:, :3]
    obj = np.asarray(traj["object_pos"][b], np.float64)
    observed = dict(object_effect(obj, actor.base_yaw))
    observed["approach"] = approach_angle(tcp, obj[0], info.table_z, actor.base_yaw)
    return Observation(
        scenario=s,
        theta=theta,
        paper_angle=paper,
        images=renderer.render(traj["qpos"][b]),
        joint=np.asarray(traj["joint"][b], np.float32),
        object_pos=obj.astype(np.float32),
        qpos=np.asarray(traj["qpos"][b]),
        cond=actor_conditioning_step(obj, hand, int(traj["touch_step"][b])),
        expected=expected_responses(s.action, theta, actor.base_yaw, observer.base_yaw),
        observed=observed,
        actor_yaw=float(actor.base_yaw),
        observer_yaw=float(observer.base_yaw),
    )
