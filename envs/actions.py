"""Scripted push / grasp / pull plans: Cartesian waypoints of the acting hand's tool centre point.

Plans follow the published episodes (measured on data2020's endpoint files): the hand stays
horizontal, its tool axis along its yaw. From the start pose (hand raised above the object,
pointing forward) it swings about the object's vertical axis to the action's yaw while it comes
down and draws back to a point behind the object, then:

- push:  the open hand, pointing along theta, moves from behind the object until the object
         has moved `PUSH_DISTANCE` along theta; the object passes between the spread fingers
         and is pushed by the palm's face.
- grasp: same approach; the hand starts closing while it moves forward around the object,
         closes on it and lifts it `LIFT_HEIGHT` (drawing it a little towards the agent where
         a straight lift would hit its own forearm: `lift_retreat`).
- pull:  theta must point back towards the agent (|theta - pi| <= PULL_MAX_ANGLE): the hand
         reaches over to the object's far side, pointing back at the agent, closes part-way
         into a cage around it and draws it `PUSH_DISTANCE` towards the agent, then opens.

theta is the direction, in the acting agent's frame (0 = straight ahead, away from its base;
counter-clockwise seen from above), in which the object is meant to move. Plans aim at the
object's actual start position. Durations vary as in the published episodes (lengths 34-114
frames, contact at frames 28-79): the swing's length grows with the yaw it turns through, and
the speeds of the swing, the descent and the push are drawn per episode (`Timing`). The swing
runs at constant speed with short ramps, as the published one does (it is moving in the first
recorded row); the other segments follow minimum-jerk profiles.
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
# Object travel of push and pull, and the grasp's lift (m): the published episodes' medians
# (moves 0.325-0.346 m, median 0.335; grasps lift 0.242-0.27 m, median 0.260).
PUSH_DISTANCE = 0.335
LIFT_HEIGHT = 0.26
PULL_MAX_ANGLE = math.pi / 3  # pull directions within this angle of "towards the agent"
# Palm face to the object's surface where the swing ends (m). The published pushes end their
# approach about 0.15 m behind the object and push from there; grasps start nearer.
PRE_GAP = {"push": 0.12, "grasp": 0.05, "pull": 0.05}
SAFE_CLEARANCE = 0.02  # the swing ends this far above the object's top (m)
HAND_BELOW_AXIS = 0.054  # the lowest point of the hand under its tool axis (m)
TABLE_CLEARANCE = 0.01  # the hand's lowest point above the table while it works (m)
CAGE_CLEARANCE = 0.012  # finger pads to the object while the hand moves forward around it (m)
PULL_PRESS = 0.004  # the pull's palm and cage press this far into the object's outline (m)
HOLD = 0.05  # s at the end of every plan
SWING_BLEND = 0.03  # the swing's speed ramps take this fraction of it (see `trapezoid`)


@dataclasses.dataclass(frozen=True)
class Timing:
    """Speeds of one episode. swing_rate: hand yaw rate (rad/s) of the swing; swing_min (s):
    the shortest swing (the descent from the start pose); descend (s): the last drop behind the
    object; push speed (m/s); close (s): the grasp's closing; lift (s): the grasp's lift."""

    swing_rate: float = 1.2
    swing_min: float = 0.8
    descend: float = 0.2
    push_speed: float = 0.2
    close: float = 0.3
    lift: float = 0.45


TIMING_SPREAD = 0.15  # sample_timing draws each speed within +-15 % of Timing()'s


def sample_timing(rng: np.random.Generator) -> Timing:
    """Timing() with every field scaled by a factor uniform in 1 +- TIMING_SPREAD."""
    base = Timing()
    names = [f.name for f in dataclasses.fields(Timing)]
    scale = 1 + TIMING_SPREAD * rng.uniform(-1, 1, len(names))
    return Timing(**{n: getattr(base, n) * s for n, s in zip(names, scale, strict=True)})


@dataclasses.dataclass(frozen=True)
class CartesianPlan:
    """Waypoints [K] of the acting hand; segment k runs from times[k] to times[k + 1].

    times [K] (s, times[0] = 0, times[-1] = duration), tcp [K, 3] world position, yaw [K] world yaw
    of the hand's tool axis (unwrapped: consecutive values differ by the turn made), opening [K]
    hand opening (0 open .. robot.HAND_CLOSED). clock [K - 1]: segments with the same id are one
    motion under one time scaling (id 0: the swing's arc). contact_time: when the hand is
    planned to meet the object (s).
    """

    action: str
    theta: float
    agent: str
    times: np.ndarray
    tcp: np.ndarray
    yaw: np.ndarray
    opening: np.ndarray
    clock: np.ndarray
    contact_time: float

    @property
    def duration(self) -> float:
        return float(self.times[-1])


def validate_action(action: str, theta: float, agent: str, info: SceneInfo) -> None:
    """Raises ValueError for an unknown action/agent, a missing agent, our robot asked to act
    beside another agent (it waits in its idle pose there: plans start from the start pose) or
    a bad pull angle."""
    if action not in ACTIONS:
        raise ValueError(f"unknown action {action!r}; expected one of {ACTIONS}")
    if agent not in AGENTS:
        raise ValueError(f"unknown agent {agent!r}; expected one of {AGENTS}")
    if agent not in info.agents:
        raise ValueError(f"scene variant {info.config.variant!r} has no {agent!r} agent")
    if agent == "self" and info.config.has_other:
        raise ValueError(
            f"scene variant {info.config.variant!r} has another agent: there our robot waits in "
            "its idle pose and only agent 'other' acts"
        )
    if not np.isfinite(theta):
        raise ValueError(f"theta must be finite, got {theta}")
    if action == "pull" and abs(wrap_angle(theta - math.pi)) > PULL_MAX_ANGLE + 1e-9:
        raise ValueError(f"pull theta {theta:.3f} does not point back towards the agent")


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def _grasp_opening(info: SceneInfo, clearance: float) -> float:
    """Opening whose pads clear the object's side by `clearance` (the pads close along x)."""
    reach = info.object_radius + robot.PAD_RADIUS + clearance
    return robot.opening_for_pad_x(reach)


def _swing(home, home_yaw: float, centre, yaw: float, standoff: float, height: float, n: int):
    """TCP [n - 1, 3] and yaw [n - 1] turning about the object's vertical axis from the start to
    (yaw, standoff behind the centre, height): yaw, distance and height change together, the
    hand pointing at the object's axis throughout (so it never sweeps through the object)."""
    turn = float(wrap_angle(yaw - home_yaw))
    s = np.linspace(0, 1, n)[1:]
    yaws = home_yaw + turn * s
    home_off = np.asarray(home[:2]) - centre[:2]
    home_r = -float(home_off @ [math.cos(home_yaw), math.sin(home_yaw)])  # behind = positive
    r = home_r + (standoff - home_r) * s
    u = np.stack([np.cos(yaws), np.sin(yaws)], 1)
    xy = centre[:2] - r[:, None] * u
    z = home[2] + (height - home[2]) * s
    return np.c_[xy, z], yaws


def plan_action(
    action: str,
    theta: float,
    info: SceneInfo,
    agent: str = "self",
    object_pos: np.ndarray | None = None,
    timing: Timing | None = None,
    lift_retreat: float = 0.0,
    pre_gap: float | None = None,
    work_lift: float = 0.0,
) -> CartesianPlan:
    """Waypoints of `action` along agent-frame angle `theta` for the agent named `agent`,
    aimed at the object at `object_pos` [3] (default: its start in the scene).

    lift_retreat (m): a grasp lifts towards the agent's base by this much as it rises (the
    rollout planner uses it where the straight lift would bring the object into the arm's own
    forearm: pointing back at its base, the arm reaches over the object). pre_gap (m): the palm
    face's gap to the object where the swing ends (default PRE_GAP[action]; the planner
    shortens it where the arm cannot reach that far). work_lift (m): push / pull this much above
    the object's centre (the planner raises the hand where the arm would graze the object).
    """
    validate_action(action, theta, agent, info)
    timing = timing or Timing()
    ag = info.agents[agent]
    obj = info.object_start.copy() if object_pos is None else np.asarray(object_pos, float)
    yaw = ag.base_yaw + theta  # the hand points along the object's motion
    u = np.array([math.cos(yaw), math.sin(yaw), 0.0])  # tool axis
    r = info.object_radius
    work_z = max(obj[2] + work_lift, info.table_z + HAND_BELOW_AXIS + TABLE_CLEARANCE)
    face = robot.TCP_OFFSET - robot.PUSH_OFFSET  # palm face behind the TCP
    gap = PRE_GAP[action] if pre_gap is None else float(pre_gap)
    standoff = r + gap - face  # TCP behind the object's centre where the swing ends
    # The swing ends above the object's top (clear of it), then the hand comes straight down.
    safe_z = max(work_z, obj[2] + info.object_half_height + HAND_BELOW_AXIS + SAFE_CLEARANCE)
    turn = abs(float(wrap_angle(yaw - ag.home_yaw)))
    t_swing = max(timing.swing_min, turn / timing.swing_rate)
    n = max(3, int(math.ceil(turn / 0.15)) + 2)  # waypoints every <= ~9 degrees of the swing
    tcp_sw, yaw_sw = _swing(ag.home_tcp, ag.home_yaw, obj, yaw, standoff, safe_z, n)
    way = [(t_swing / (n - 1), p, y, 0.0) for p, y in zip(tcp_sw, yaw_sw, strict=True)]
    yaw = float(yaw_sw[-1])  # unwrapped
    way.append((timing.descend, np.r_[tcp_sw[-1][:2], work_z], yaw, 0.0))
    contact_time = t_swing + timing.descend
    if action == "push":
        # the object's centre ends PUSH_DISTANCE on, held between the palm's pads
        end = obj + (PUSH_DISTANCE + robot.TCP_OFFSET - robot.palm_centre_depth(r)) * u
        end[2] = work_z
        t_push = (PUSH_DISTANCE + gap) / timing.push_speed
        contact_time += _min_jerk_time(gap / (PUSH_DISTANCE + gap)) * t_push
        way.append((t_push, end, yaw, 0.0))
    elif action == "grasp":
        centre = np.array([obj[0], obj[1], work_z])
        t_fwd = (standoff + 0.02) / timing.push_speed
        way.append((t_fwd, centre, yaw, _grasp_opening(info, CAGE_CLEARANCE)))
        way.append((timing.close, centre, yaw, robot.HAND_CLOSED))
        home = ag.base_pos[:2] - centre[:2]
        back = np.r_[lift_retreat * home / max(np.linalg.norm(home), 1e-9), LIFT_HEIGHT]
        way.append((timing.lift, centre + back, yaw, robot.HAND_CLOSED))
        contact_time += t_fwd + 0.5 * timing.close
    else:  # pull: reach to the touch, cage, draw back, open
        touch = np.array([*(obj[:2] - (r - face + PULL_PRESS) * u[:2]), work_z])
        cage = _grasp_opening(info, -PULL_PRESS)
        t_fwd = (gap + PULL_PRESS) / (0.5 * timing.push_speed)
        way.append((t_fwd, touch, yaw, 0.0))
        way.append((timing.close, touch, yaw, cage))
        end = touch + PUSH_DISTANCE * u
        way.append((PUSH_DISTANCE / timing.push_speed, end, yaw, cage))
        way.append((timing.close, end, yaw, 0.0))
        contact_time += t_fwd
    way.append((HOLD, *way[-1][1:]))
    times = np.concatenate([[0.0], np.cumsum([w[0] for w in way])])
    tcp = np.stack([ag.home_tcp] + [np.asarray(w[1], float) for w in way])
    yaws = np.array([ag.home_yaw] + [w[2] for w in way])
    opening = np.array([ag.home_ctrl[-1]] + [w[3] for w in way])
    clock = np.r_[np.zeros(n - 1, int), np.arange(1, len(way) - n + 2)]
    return CartesianPlan(
        action, float(theta), agent, times, tcp, yaws, opening, clock, contact_time
    )


def _min_jerk_time(fraction: float) -> float:
    """The time fraction at which a minimum-jerk motion has covered `fraction` of its way."""
    s = np.linspace(0, 1, 2001)
    return float(np.interp(fraction, min_jerk(s), s))


def min_jerk(s):
    """Minimum-jerk time scaling of s in [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def trapezoid(s, blend: float = SWING_BLEND):
    """Time scaling of s in [0, 1] at constant speed between linear speed ramps over the first
    and last `blend` of the time (the published swings start and run at full speed)."""
    s = np.clip(s, 0.0, 1.0)
    a = blend
    k = 1.0 / (1.0 - a)
    return np.where(
        s < a,
        0.5 * k * s**2 / a,
        np.where(s > 1 - a, 1 - 0.5 * k * (1 - s) ** 2 / a, k * (s - 0.5 * a)),
    )


def sample_plan(plan: CartesianPlan, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TCP [N, 3], yaw [N] and opening [N] of the plan at times t [N] (clamped to the plan).

    Each clock group of segments runs under one time scaling -- the swing (group 0) under
    `trapezoid`, the others under `min_jerk`; within a group the hand moves linearly from
    waypoint to waypoint.
    """
    t = np.clip(np.asarray(t, float), 0.0, plan.duration)
    k = np.clip(np.searchsorted(plan.times, t, side="right") - 1, 0, len(plan.times) - 2)
    ids = np.arange(len(plan.clock))
    first = np.array([ids[plan.clock == c][0] for c in plan.clock])
    last = np.array([ids[plan.clock == c][-1] + 1 for c in plan.clock])
    t0, t1 = plan.times[first[k]], plan.times[last[k]]
    u = np.where(t1 > t0, (t - t0) / np.maximum(t1 - t0, 1e-12), 1.0)
    s = np.where(plan.clock[k] == 0, trapezoid(u), min_jerk(u))
    # progress through the group in waypoints, then linear between neighbouring waypoints
    pos = first[k] + s * (last[k] - first[k])
    j = np.clip(np.floor(pos).astype(int), 0, len(plan.times) - 2)
    f = pos - j
    lerp = lambda v: v[j] + (v[j + 1] - v[j]) * (f[:, None] if v.ndim == 2 else f)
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
