"""Scripted push / grasp / pull plans: Cartesian waypoints of the acting hand's tool centre point.

A plan is a pure function of (action, theta, scene info, agent). theta is the direction, in the
acting agent's frame (0 = straight ahead, away from its base; pi = towards its base; counter-
clockwise seen from above), in which the hand travels into the object and so the direction the
object is meant to move:

- push:  the open hand comes down `PRE_DISTANCE` behind the object (opposite theta), sweeps along
         theta so that the object passes between the two leading fingers and is pushed by the
         trailing one, until the object is `PUSH_DISTANCE` from its start.
- grasp: same approach, the hand closes part-way while it slides around the object (never touching
         it), closes on it and lifts it `LIFT_HEIGHT`.
- pull:  the open hand comes down around the object, closes part-way into a cage and drags it
         `PUSH_DISTANCE` along theta, which must point back towards the agent
         (|theta - pi| <= PULL_MAX_ANGLE = pi/3).

The hand points straight down; its yaw puts the two leading fingers symmetric about theta (using
the hand's 120-degree symmetry, the yaw closest to the home yaw). Every plan lasts
EPISODE_DURATION seconds; between waypoints the motion follows a minimum-jerk profile.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from envs import robot
from envs.scene import SceneInfo

ACTIONS = ("push", "grasp", "pull")
AGENTS = ("self", "other")
EPISODE_DURATION = 5.0  # seconds, all actions
PUSH_DISTANCE = 0.30  # object travel of push and pull (m)
LIFT_HEIGHT = 0.30  # grasp lift (m)
PRE_DISTANCE = 0.15  # hand centre behind the object before the sweep (m)
PRE_HEIGHT = 0.15  # height of the approach waypoint above the working height (m)
TIP_CLEARANCE = 0.012  # fingertips above the table while working (m)
SLOW_DISTANCE = 0.015  # the push starts from rest this far before contact, to touch gently (m)
CLEARANCE = 0.008  # finger-object clearance kept while the hand surrounds the object (m)
PULL_MAX_ANGLE = math.pi / 3  # pull directions within this angle of "towards the agent"


@dataclasses.dataclass(frozen=True)
class CartesianPlan:
    """Waypoints [K] of the acting hand; segment k runs from times[k] to times[k + 1].

    times [K] (s, times[0] = 0, times[-1] = duration), tcp [K, 3] world position, yaw [K] world yaw
    of the hand's forward axis, opening [K] hand opening (0 open .. robot.HAND_CLOSED).
    """

    action: str
    theta: float
    agent: str
    times: np.ndarray
    tcp: np.ndarray
    yaw: np.ndarray
    opening: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])


def validate_action(action: str, theta: float, agent: str, info: SceneInfo) -> None:
    """Raises ValueError for an unknown action/agent, a missing agent or a bad pull angle."""
    if action not in ACTIONS:
        raise ValueError(f"unknown action {action!r}; expected one of {ACTIONS}")
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; expected one of {AGENTS}")
    if agent not in info.agents:
        raise ValueError(f"scene variant {info.config.variant!r} has no {agent!r} agent")
    if not np.isfinite(theta):
        raise ValueError(f"theta must be finite, got {theta}")
    if action == "pull" and abs(wrap_angle(theta - math.pi)) > PULL_MAX_ANGLE + 1e-9:
        raise ValueError(f"pull theta {theta:.3f} does not point back towards the agent")


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def hand_yaw(direction: float, home_yaw: float) -> float:
    """Yaw of the hand travelling along world angle `direction`, nearest to `home_yaw`.

    The fingers repeat every 120 degrees, so direction + k * 120 deg are equivalent.
    """
    period = 2 * math.pi / 3
    k = np.round((home_yaw - direction) / period)
    return float(direction + k * period)


def _grasp_radius(info: SceneInfo) -> float:
    """Finger radius that lets the object slide between the leading pads and sit centred.

    A leading pad at +-60 degrees comes closest to the object's path at its inner end, at
    lateral distance R cos(30 deg) - PAD_HALF_LENGTH / 2.
    """
    reach = info.object_radius + robot.PAD_RADIUS + CLEARANCE + robot.PAD_HALF_LENGTH / 2
    return min(robot.FINGER_OPEN_RADIUS, reach / math.cos(math.pi / 6))


def _cage_radius(info: SceneInfo) -> float:
    """Finger radius that traps the object without squeezing it.

    Adjacent pads leave a gap of sqrt(3) R - PAD_HALF_LENGTH - 2 PAD_RADIUS, narrower than the
    object for this R.
    """
    return info.object_radius + robot.PAD_RADIUS + 0.006


def plan_action(action: str, theta: float, info: SceneInfo, agent: str = "self") -> CartesianPlan:
    """Waypoints of `action` along agent-frame angle `theta` for the agent named `agent`."""
    validate_action(action, theta, agent, info)
    ag = info.agents[agent]
    direction = ag.base_yaw + theta
    u = np.array([math.cos(direction), math.sin(direction), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    obj = info.object_start.copy()
    work = np.array([obj[0], obj[1], info.table_z + TIP_CLEARANCE])
    yaw = hand_yaw(direction, ag.home_yaw)
    home = ag.home_tcp
    r_open = robot.FINGER_OPEN_RADIUS
    contact_gap = robot.PAD_RADIUS + info.object_radius  # finger centre to object centre
    # (duration, tcp, yaw, opening) per waypoint, starting at home.
    if action == "push":
        behind = work - PRE_DISTANCE * u
        touch = work + (r_open - contact_gap) * u  # trailing finger meets the object
        way = [
            (0.25, home, ag.home_yaw, 0.0),
            (1.25, behind + PRE_HEIGHT * up, yaw, 0.0),
            (0.5, behind, yaw, 0.0),
            (1.1, touch - SLOW_DISTANCE * u, yaw, 0.0),
            (1.9, touch + PUSH_DISTANCE * u, yaw, 0.0),
        ]
    elif action == "grasp":
        behind = work - PRE_DISTANCE * u
        q_grasp = _grasp_radius(info) - r_open
        way = [
            (0.25, home, ag.home_yaw, 0.0),
            (1.25, behind + PRE_HEIGHT * up, yaw, 0.0),
            (0.5, behind, yaw, 0.0),
            (0.9, work, yaw, q_grasp),
            (0.5, work, yaw, robot.HAND_CLOSED),
            (1.3, work + LIFT_HEIGHT * up, yaw, robot.HAND_CLOSED),
        ]
    else:  # pull
        r_cage = _cage_radius(info)
        end = work + (PUSH_DISTANCE + r_cage - contact_gap) * u
        way = [
            (0.25, home, ag.home_yaw, 0.0),
            (1.25, work + PRE_HEIGHT * up, yaw, 0.0),
            (0.6, work, yaw, 0.0),
            (0.4, work, yaw, r_cage - r_open),
            (2.0, end, yaw, r_cage - r_open),
            (0.3, end + 0.1 * up, yaw, 0.0),
        ]
    used = sum(w[0] for w in way)
    way.append((EPISODE_DURATION - used, *way[-1][1:]))  # hold to the end
    times = np.concatenate([[0.0], np.cumsum([w[0] for w in way])])
    tcp = np.stack([home] + [np.asarray(w[1], float) for w in way])
    yaws = np.array([ag.home_yaw] + [w[2] for w in way])
    opening = np.array([0.0] + [w[3] for w in way])
    return CartesianPlan(action, float(theta), agent, times, tcp, yaws, opening)


def min_jerk(s):
    """Minimum-jerk time scaling of s in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def sample_plan(plan: CartesianPlan, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TCP [N, 3], yaw [N] and opening [N] of the plan at times t [N] (clamped to the plan)."""
    t = np.clip(np.asarray(t, float), 0.0, plan.duration)
    k = np.clip(np.searchsorted(plan.times, t, side="right") - 1, 0, len(plan.times) - 2)
    span = plan.times[k + 1] - plan.times[k]
    s = min_jerk(np.where(span > 0, (t - plan.times[k]) / np.maximum(span, 1e-12), 1.0))
    lerp = lambda v: v[k] + (v[k + 1] - v[k]) * (s[:, None] if v.ndim == 2 else s)
    return lerp(plan.tcp), lerp(plan.yaw), lerp(plan.opening)


def theta_range(action: str) -> tuple[float, float]:
    """Interval of agent-frame angles sampled for `action` (all directions for push / grasp)."""
    if action not in ACTIONS:
        raise ValueError(f"unknown action {action!r}; expected one of {ACTIONS}")
    if action == "pull":
        return math.pi - PULL_MAX_ANGLE, math.pi + PULL_MAX_ANGLE
    return 0.0, 2 * math.pi


def sample_thetas(key_or_rng, n: int, action: str = "push") -> np.ndarray:
    """n [n] angles uniform over the directions the arm reaches for `action`.

    key_or_rng: a jax PRNG key, a numpy Generator or an int seed.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    lo, hi = theta_range(action)
    if isinstance(key_or_rng, np.random.Generator):
        u = key_or_rng.uniform(size=n)
    elif isinstance(key_or_rng, int | np.integer):
        u = np.random.default_rng(int(key_or_rng)).uniform(size=n)
    else:
        u = np.asarray(jax.random.uniform(key_or_rng, (n,)), dtype=np.float64)
    return lo + (hi - lo) * u
