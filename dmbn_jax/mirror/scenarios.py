"""Scenarios of the mirror experiments as data, and their simulated observations.

A scenario is (scene: a preset of envs.scene.PRESETS plus any of its numbers overridden, acting
agent, action, angle in the actor's frame) plus jittered angles; `simulate` plans the actor's
action (envs/actions.py), runs it with contact physics (C MuJoCo), renders what our camera sees
and finds the conditioning step: just before the ACTING agent interacts with the object (its
touch, its hand starting to close, or the object starting to move). The observer waits in its
idle pose, clear of the object (envs/scene.py), so its hand plays no part.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dmbn_jax.data import normalised_time
from dmbn_jax.mirror.execution import (
    Response,
    approach_angle,
    expected_responses,
    object_top,
    scene_config,
)
from dmbn_jax.training.evaluate import conditioning_step
from envs.actions import ACTIONS, validate_action
from envs.execute import object_effect
from envs.render import RenderSettings, StateRenderer
from envs.rollout import plan_episodes, rollout_c
from envs.scene import SceneConfig, build_scene

_PER_FRAME = ("qpos", "joint", "joint_ref", "object_pos", "ee_pose", "other_joint", "other_ee_pose")
MOTION_THRESHOLD = 0.005  # m: the object has started to move (as the training evaluation's rule)
HAND_THRESHOLD = 0.005  # the actor's hand opening has started to change (ditto)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One observation case. variant: the scene preset; scene: (field, value) pairs of
    SceneConfig numbers overriding the preset's (e.g. (("other_base", (0.3, 0.4, -2.2)),));
    theta: the paper's angle (rad, actor's frame); jitter: offsets (rad) of the extra angles;
    figure / row: the paper's figure label and row ('' / 0: none); case: Table 1 case ('' none);
    paper: the paper's outcome ('egocentric', 'effect-based' or '' when the paper shows none,
    e.g. our robot acting); cond_time: the normalised time the model is told the conditioning
    image was seen at (None: its own time; a control of the time cue: it changes the
    conditioning time and nothing else); control_of: the scenario a control is compared with
    ('' none)."""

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
    scene: tuple[tuple[str, Any], ...] = ()
    cond_time: float | None = None
    control_of: str = ""

    def __post_init__(self):
        if self.cond_time is not None and not 0.0 <= self.cond_time <= 1.0:
            raise ValueError(f"scenario {self.name!r}: cond_time must be in [0, 1] or None")
        try:
            config = self.scene_at(64)
        except ValueError as err:
            raise ValueError(f"scenario {self.name!r}: {err}") from None
        if self.action not in ACTIONS:
            raise ValueError(f"scenario {self.name!r}: unknown action {self.action!r}")
        if self.agent not in ("self", "other"):
            raise ValueError(f"scenario {self.name!r}: agent must be 'self' or 'other'")
        if self.agent == "other" and not config.has_other:
            raise ValueError(f"scenario {self.name!r}: its scene has no other agent")

    def scene_at(self, image_size: int) -> SceneConfig:
        """Its SceneConfig rendered at image_size."""
        return scene_config(self.variant, image_size, dict(self.scene))

    @property
    def scene_key(self) -> tuple:
        """Scenarios with equal keys share one built scene."""
        return (self.variant, self.scene)

    @property
    def thetas(self) -> tuple[float, ...]:
        """The paper's angle first, then the jittered ones."""
        return (self.theta, *(self.theta + j for j in self.jitter))


def _overrides(scene: Mapping | None) -> tuple[tuple[str, Any], ...]:
    """Sorted (field, value) pairs of the non-None entries (lists as tuples)."""
    items = dict(scene or {}).items()
    return tuple(
        sorted((str(k), tuple(v) if isinstance(v, list) else v) for k, v in items if v is not None)
    )


def _cond_time(value) -> float | None:
    """None or a negative value (ml_collections fields cannot be None-or-float): own time."""
    return None if value is None or float(value) < 0 else float(value)


def scenarios_from_config(entries: Mapping) -> list[Scenario]:
    """Scenarios from a config section name -> {variant, scene (SceneConfig overrides, None
    keeps the preset's), agent, action, theta_deg, jitter_deg, figure, row, case, paper,
    cond_time (None or a negative value: the frame's own time), control_of} (angles in degrees
    there); ValueError for a control_of that names no scenario."""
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
                scene=_overrides(e.get("scene")),
                cond_time=_cond_time(e.get("cond_time")),
                control_of=str(e.get("control_of", "")),
            )
        )
    if not out:
        raise ValueError("no scenarios given")
    names = {s.name for s in out}
    for s in out:
        if s.control_of and s.control_of not in names:
            raise ValueError(f"scenario {s.name!r}: control_of {s.control_of!r} is no scenario")
    return out


@dataclasses.dataclass(frozen=True)
class Observation:
    """One simulated episode of a scenario at one angle, as our camera saw it.

    images uint8 [T, H, W, 3]; joint float32 [T, 7] (OUR robot's joint references, the mirror
    data's joint modality: the truth when we act); object_pos [T, 3]; qpos [T, nq]; cond: the
    conditioning step; expected: the egocentric and effect-based responses; observed: the
    actor's measured outcome in its frame (object_effect keys + 'approach'); actor_yaw,
    observer_yaw: base yaws (rad, world).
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

    @property
    def cond_time(self) -> float:
        """The normalised time the model is given with the conditioning image: the
        scenario's cond_time, else the frame's own (cond / (T - 1))."""
        if self.scenario.cond_time is not None:
            return float(self.scenario.cond_time)
        return float(normalised_time(len(self.images))[self.cond])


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
    by_scene: dict[tuple, list[Scenario]] = {}
    for s in scenarios:
        by_scene.setdefault(s.scene_key, []).append(s)
    built = {k: build_scene(items[0].scene_at(image_size)) for k, items in by_scene.items()}
    for k, items in by_scene.items():  # every check before any physics
        for s in items:
            for theta in s.thetas:
                validate_action(s.action, theta, s.agent, built[k][1])
    out = []
    for k, items in by_scene.items():
        model, info = built[k]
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
    n = int(traj["length"][b])  # the batch is padded to its longest episode
    touch = int(traj["touch_step"][b])
    traj = {k: v[b, :n] for k, v in traj.items() if k in _PER_FRAME}
    prefix = "" if s.agent == "self" else "other_"
    hand, tcp = traj[prefix + "joint"][:, -1], traj[prefix + "ee_pose"][:, :3]
    obj = np.asarray(traj["object_pos"], np.float64)
    observed = dict(object_effect(obj, actor.base_yaw))
    observed["approach"] = approach_angle(tcp, obj[0], object_top(info), actor.base_yaw)
    return Observation(
        scenario=s,
        theta=theta,
        paper_angle=paper,
        images=renderer.render(traj["qpos"]),
        joint=np.asarray(traj["joint_ref"], np.float32),
        object_pos=obj.astype(np.float32),
        qpos=np.asarray(traj["qpos"]),
        cond=actor_conditioning_step(obj, hand, touch),
        expected=expected_responses(s.action, theta, actor.base_yaw, observer.base_yaw),
        observed=observed,
        actor_yaw=float(actor.base_yaw),
        observer_yaw=float(observer.base_yaw),
    )
