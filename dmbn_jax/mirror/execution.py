"""The mirror-system judge (paper 5.5-5.7): what did the model imagine, and whose frame is it in?

The paper judged by eye; here every imagined trajectory is judged by stated criteria
(`THRESHOLDS`, written beside every result):

- From the joints (image + joint model): the predicted joint trajectory is EXECUTED on our robot
  in the default scene (position references, contact physics; envs/execute.py), its hand
  commanded by a stated rule (`HandRule`: the reference as given, or our hand as a gripper that
  closes past a threshold and stays closed), the same for every joint source. The object
  rose more than LIFT_THRESHOLD: a grasp, its angle the direction in which the hand approached
  the object (where it first came down past the object's top + APPROACH_ABOVE_TOP); otherwise
  it travelled more than MOVE_THRESHOLD on the table: a push, its angle the direction of
  travel; otherwise no action.
- From the images (both models): the training trajectory nearest to the predicted frames
  (mean squared pixel difference at PHASES common normalised times: the model imagines in
  normalised time, and episodes differ in length) gives the action and the angle.
- Measured against the prediction that ignores what it sees (the training-mean trajectory of
  the same length, `mirror_study.mean_prediction`), whose nearest distance is d_mean:
  - disturbed ("Fail", as in Table 1): the prediction is farther from every training
    trajectory than d_mean, or than the DISTURBED_PERCENTILE-th percentile of the same distance
    over the model's own test predictions, whichever is smaller (`disturbed_limit`): a bad
    model's spread cannot loosen it;
  - uninformative: not disturbed, but not nearer than (1 - UNINFORMATIVE_MARGIN) * d_mean
    (`informative`): it says no more than the mean does, so it is neither egocentric nor
    effect-based (the training-mean prediction itself is always uninformative).
- Verdict (`verdict`): 'egocentric' if the response is the observed action at the observed
  angle in OUR body frame (the actor's angle in ITS frame), 'effect-based' if it moves the
  object the same way in the world frame, each within ANGLE_TOLERANCE; else 'other' ('fail'
  when disturbed, 'uninformative' when uninformative). Our repertoire is push + grasp at
  all angles, so a pull (moving the object along theta, towards the puller) maps to a push
  along the same angle (`repertoire_action`). Chance rates: chance.py.

Angles are in an agent's body frame (envs/actions.py: 0 = straight ahead, away from its base,
pi = towards it, counter-clockwise from above); the mapping between frames comes from the
agents' base yaws in the built scene (`expected_responses`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs.execute import execute, object_effect
from envs.robot import HAND_CLOSED
from envs.scene import SceneConfig, SceneInfo, build_scene, config_from_mapping

LIFT_THRESHOLD = 0.15  # m: the executed object's final rise above which the action is a grasp
MOVE_THRESHOLD = 0.10  # m: else its horizontal travel above which it is a push
APPROACH_ABOVE_TOP = 0.02  # m: a grasp's angle is read where the TCP first comes this close
# above the object's top (on the way down behind it)
PHASES = 32  # normalised times (0..1) at which the image judge compares trajectories
ANGLE_TOLERANCE = math.radians(45)  # a response matches an expected angle within this
DISTURBED_PERCENTILE = 99.0  # of the nearest-trajectory distance over the model's test predictions
UNINFORMATIVE_MARGIN = 0.10  # informative: nearer than (1 - this) x the mean prediction's distance
IMITATION_MIN_EFFECT = 0.20  # m: executed imitation moves or lifts the object at least this
IMITATION_ANGLE_TOLERANCE = math.radians(20)  # and along the observed direction within this
REPERTOIRE = ("push", "grasp")
VERDICTS = ("egocentric", "effect-based", "other", "uninformative", "fail")
EXPECTED = ("egocentric", "effect-based")

THRESHOLDS = {
    "lift_threshold_m": LIFT_THRESHOLD,
    "move_threshold_m": MOVE_THRESHOLD,
    "approach_above_object_top_m": APPROACH_ABOVE_TOP,
    "image_judge_phases": PHASES,
    "angle_tolerance_deg": math.degrees(ANGLE_TOLERANCE),
    "disturbed_percentile": DISTURBED_PERCENTILE,
    "disturbed_rule": "nearest-trajectory distance > min(the training-mean prediction's, "
    "the disturbed_percentile-th percentile of the model's own test predictions')",
    "uninformative_margin": UNINFORMATIVE_MARGIN,
    "uninformative_rule": "not disturbed and distance >= (1 - uninformative_margin) x the "
    "training-mean prediction's: verdict 'uninformative' (neither egocentric nor effect-based)",
    "joint_verdict_rule": "the executed joints of a prediction that is disturbed or "
    "uninformative by its images get the same verdict",
    "imitation_min_effect_m": IMITATION_MIN_EFFECT,
    "imitation_angle_tolerance_deg": math.degrees(IMITATION_ANGLE_TOLERANCE),
}


HAND_RULES = ("reference", "gripper")


@dataclasses.dataclass(frozen=True)
class HandRule:
    """How the executor commands the hand (the 7th joint value: 0 open .. HAND_CLOSED closed).

    'reference': as given, like the arm's joints (the default). 'gripper': our hand as the
    scripted collector commands it (envs/actions.py): open, a grasp's cage part-way (61 % of the
    way to closed), then closed to the end of the episode; no push or grasp ever reopens it.
    So the reference is kept until it first comes `threshold` (a fraction in (0, 1)) of the way
    from open to closed, and from that frame on the hand is commanded fully closed: a hand
    command that stops part way (a mean over closing times) still grips, one that never gets
    there stays as given. threshold is unused by 'reference'.
    """

    name: str = "reference"
    threshold: float = 0.5

    def __post_init__(self):
        if self.name not in HAND_RULES:
            raise ValueError(f"unknown hand rule {self.name!r}; use one of {HAND_RULES}")
        t = float(self.threshold)
        if not (math.isfinite(t) and 0.0 < t < 1.0):
            raise ValueError(f"hand threshold must be a fraction in (0, 1), got {self.threshold!r}")

    @classmethod
    def of(cls, execution: Mapping[str, Any] | None) -> HandRule:
        """The rule of a mirror config's `execution` part (hand, hand_threshold; None or
        missing keys: the default)."""
        e = dict(execution or {})
        return cls(str(e.get("hand", cls.name)), float(e.get("hand_threshold", cls.threshold)))

    @property
    def is_default(self) -> bool:
        return self.name == "reference"

    def __str__(self) -> str:
        if self.is_default:
            return "reference (the hand command as given)"
        return f"gripper (closed from {100 * self.threshold:g} % of the way to closed)"

    def to_dict(self) -> dict[str, Any]:
        return {"hand": self.name} | ({} if self.is_default else {"hand_threshold": self.threshold})

    def apply(self, joints: np.ndarray) -> np.ndarray:
        """joints [..., T, 7] (the hand last) -> the references the executor replays."""
        out = np.array(joints, np.float64)
        if self.is_default:
            return out
        closed = out[..., -1] / HAND_CLOSED >= self.threshold  # [..., T]
        out[..., -1] = np.where(np.cumsum(closed, axis=-1) > 0, HAND_CLOSED, out[..., -1])
        return out


def rules(hand: HandRule) -> dict[str, Any]:
    """THRESHOLDS and the hand rule: every stated rule of a judged result."""
    return THRESHOLDS | {"execution_hand_rule": str(hand)}


def scene_config(
    variant: str, image_size: int, overrides: Mapping[str, Any] | None = None
) -> SceneConfig:
    """The scene of preset `variant` (envs.scene.PRESETS) with `overrides` (SceneConfig field
    numbers; None values keep the preset's): the ONE place the mirror experiments make scenes
    (scenario scenes, the default scene imagined actions are executed in). ValueError for an
    unknown variant or field, or a bad value."""
    return config_from_mapping(variant, overrides or {}, image_size=int(image_size))


def wrap(angle):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(angle, np.float64) + math.pi) % (2 * math.pi) - math.pi


def angle_between(a, b):
    """Absolute angular difference(s) in [0, pi]."""
    return np.abs(wrap(np.asarray(a) - np.asarray(b)))


@dataclasses.dataclass(frozen=True)
class Response:
    """An action of our repertoire: action 'push' | 'grasp', theta (rad) in our body frame."""

    action: str
    theta: float

    def __str__(self) -> str:
        return f"{self.action} {math.degrees(float(wrap(self.theta))):.0f} deg"


def repertoire_action(action: str) -> str:
    """Our action with the same kind of object motion: push and pull move it along theta
    (a pull along theta = pi drags it towards the actor), a grasp lifts it."""
    if action in ("push", "pull"):
        return "push"
    if action == "grasp":
        return "grasp"
    raise ValueError(f"unknown action {action!r}; expected push, pull or grasp")


def expected_responses(
    action: str, theta: float, actor_yaw: float, observer_yaw: float
) -> dict[str, Response]:
    """The egocentric and the effect-based response to an actor doing `action` at its
    body-frame angle `theta` (rad), from the two agents' base yaws (world, rad).

    egocentric: the same action at the same angle in the observer's own frame (the other pulls
    towards itself -> we move the object towards ourselves). effect-based: the object moves
    the same way in the world: world angle actor_yaw + theta, seen from the observer's frame.
    """
    ours = repertoire_action(action)
    return {
        "egocentric": Response(ours, float(wrap(theta))),
        "effect-based": Response(ours, float(wrap(actor_yaw + theta - observer_yaw))),
    }


def verdict(
    response: Response | None,
    expected: Mapping[str, Response],
    disturbed: bool = False,
    uninformative: bool = False,
) -> str:
    """'fail' if disturbed; else 'uninformative' if uninformative; else the expected response
    (egocentric / effect-based) of the same action whose angle is within ANGLE_TOLERANCE of the
    response's (the nearer if both; equal distances count as egocentric); else 'other' (also
    when no action was recognised)."""
    if disturbed:
        return "fail"
    if uninformative:
        return "uninformative"
    if response is None:
        return "other"
    best, best_diff = "other", math.inf
    for name in EXPECTED:
        e = expected[name]
        diff = float(angle_between(response.theta, e.theta))
        if e.action == response.action and diff <= ANGLE_TOLERANCE and diff < best_diff:
            best, best_diff = name, diff
    return best


# ------------------------------------------------------------------------ from the images


@dataclasses.dataclass(frozen=True)
class Library:
    """The training trajectories the image judge compares with: images uint8 [N, T, H, W, 3]
    (the model's image size), lengths int [N], actions (N labels), thetas [N] (rad, our frame),
    indices int [N] (episode indices in the dataset)."""

    images: np.ndarray
    lengths: np.ndarray
    actions: tuple[str, ...]
    thetas: np.ndarray
    indices: np.ndarray

    def __post_init__(self):
        n = self.images.shape[0]
        if n == 0:
            raise ValueError("the image judge needs at least one training trajectory")
        if not (len(self.lengths) == len(self.actions) == len(self.thetas) == n):
            raise ValueError("library arrays differ in length")
        unknown = sorted(set(self.actions) - set(REPERTOIRE))
        if unknown:
            raise ValueError(f"training actions {unknown} are not in our repertoire {REPERTOIRE}")

    def response(self, i: int) -> Response:
        return Response(self.actions[i], float(self.thetas[i]))


@jax.jit
def _frame_distances(pred: jax.Array, lib: jax.Array) -> jax.Array:
    """Squared distance [Q, N, T] of every predicted frame to the library frame of the same
    step: pred float32 [Q, T, F] in [0, 1], lib uint8 [N, T, F]."""
    lib = lib.astype(jnp.float32) / 255.0
    cross = jnp.einsum("qtf,ntf->qnt", pred, lib)
    sq = jnp.sum(jnp.square(pred), -1)[:, None, :] + jnp.sum(jnp.square(lib), -1)[None]
    return jnp.maximum(sq - 2.0 * cross, 0.0)


def phase_frames(x: np.ndarray, lengths: np.ndarray, phases: int = PHASES) -> np.ndarray:
    """x [B, T, ...] at `phases` normalised times linspace(0, 1) of each episode's own length
    (lengths [B]; the nearest recorded frame) -> [B, phases, ...]."""
    lengths = np.clip(np.asarray(lengths, np.int64), 1, x.shape[1])
    idx = np.rint(np.linspace(0.0, 1.0, phases)[None] * (lengths[:, None] - 1)).astype(np.int64)
    return np.take_along_axis(x, idx.reshape(*idx.shape, *([1] * (x.ndim - 2))), axis=1)


def trajectory_distances(
    pred_images: np.ndarray,
    library: Library,
    lengths: np.ndarray | None = None,
    chunk: int = 16,
) -> np.ndarray:
    """Per-frame distance [Q, N] of predicted trajectories to every library trajectory: the mean
    over PHASES normalised times (each trajectory at its own length) of the mean squared pixel
    difference ([0, 1] units).

    pred_images: float [Q, T, H, W, 3] in [0, 1] (or uint8); lengths [Q]: their valid steps
    (default T). The library goes through in chunks of `chunk` trajectories (bounded memory;
    the last chunk is padded so one program serves all).
    """
    pred = np.asarray(pred_images)
    if pred.shape[2:] != library.images.shape[2:]:
        raise ValueError(
            f"predicted frames {pred.shape[2:]} != training frames {library.images.shape[2:]}"
        )
    q, n = pred.shape[0], library.images.shape[0]
    lengths = np.full(q, pred.shape[1]) if lengths is None else np.asarray(lengths)
    pred = phase_frames(pred, lengths)
    pred = pred.astype(np.float32) / 255.0 if pred.dtype == np.uint8 else pred.astype(np.float32)
    lib = phase_frames(library.images, library.lengths)
    frame = int(np.prod(lib.shape[2:]))
    pred_flat = jnp.asarray(pred.reshape(q, PHASES, frame))
    size = min(chunk, n)
    parts = []
    for start in range(0, n, size):
        idx = np.minimum(np.arange(start, start + size), n - 1)
        block = lib[idx].reshape(size, PHASES, frame)
        parts.append(np.asarray(_frame_distances(pred_flat, block))[:, : min(size, n - start)])
    per_step = np.concatenate(parts, axis=1).astype(np.float64) / frame  # [Q, N, PHASES]
    return per_step.mean(axis=2)


def nearest(
    pred_images: np.ndarray, library: Library, lengths: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(position in the library int [Q], distance [Q]) of each prediction's nearest training
    trajectory (see `trajectory_distances`; lengths [Q]: the predictions' valid steps)."""
    d = trajectory_distances(pred_images, library, lengths)
    idx = np.argmin(d, axis=1)
    return idx, d[np.arange(d.shape[0]), idx]


def disturbed_threshold(test_distances: Sequence[float]) -> float:
    """The DISTURBED_PERCENTILE-th percentile of the nearest-trajectory distances of a model's
    test predictions: a prediction farther than this from every training trajectory is
    disturbed."""
    d = np.asarray(test_distances, np.float64)
    if d.size == 0 or not np.all(np.isfinite(d)):
        raise ValueError("the disturbed threshold needs finite test distances")
    return float(np.percentile(d, DISTURBED_PERCENTILE))


def disturbed_limit(own_threshold: float, mean_distance) -> np.ndarray:
    """The distance above which a prediction is disturbed: the smaller of the model's own
    threshold (`disturbed_threshold`; inf for none) and the training-mean prediction's nearest
    distance(s) mean_distance (per observation)."""
    return np.minimum(float(own_threshold), np.asarray(mean_distance, np.float64))


def informative(distance, mean_distance) -> np.ndarray:
    """bool: nearer its nearest training trajectory than (1 - UNINFORMATIVE_MARGIN) x the
    training-mean prediction's nearest distance (both per prediction)."""
    d, m = np.asarray(distance, np.float64), np.asarray(mean_distance, np.float64)
    return d < (1.0 - UNINFORMATIVE_MARGIN) * m


def image_verdict(
    response: Response,
    expected: Mapping[str, Response],
    distance: float,
    own_threshold: float,
    mean_distance: float,
) -> str:
    """The image judge's verdict on one prediction (see the module doc): disturbed, then
    uninformative, then `verdict`."""
    disturbed = bool(distance > disturbed_limit(own_threshold, mean_distance))
    uninformative = not bool(informative(distance, mean_distance))
    return verdict(response, expected, disturbed, uninformative)


# ------------------------------------------------------------------------ from the joints


@dataclasses.dataclass(frozen=True)
class Executed:
    """One executed joint trajectory: response (None: no action), the object's effect
    (object_effect: push_distance, lift_height, max_lift_height, direction in our frame), the
    approach angle (rad, our frame; nan if the hand never came down) and the rollout's qpos
    [T, nq], joint [T, 7], object_pos [T, 3]."""

    response: Response | None
    effect: dict[str, float]
    approach: float
    qpos: np.ndarray
    joint: np.ndarray
    object_pos: np.ndarray


def approach_angle(tcp: np.ndarray, object_start: np.ndarray, top_z: float, yaw: float) -> float:
    """Angle (rad, in the frame of an agent of base yaw `yaw`) in which the hand approached the
    object: from the TCP where it first came below top_z + APPROACH_ABOVE_TOP (top_z: the
    object's top, world m) towards the object's start. tcp [T, 3]; nan if it never came that
    low or came down on the object."""
    low = np.flatnonzero(np.asarray(tcp)[:, 2] < top_z + APPROACH_ABOVE_TOP)
    if low.size == 0:
        return math.nan
    d = np.asarray(object_start[:2], np.float64) - np.asarray(tcp[low[0], :2], np.float64)
    if np.linalg.norm(d) < 1e-3:
        return math.nan
    return float(wrap(math.atan2(d[1], d[0]) - yaw))


def object_top(info: SceneInfo) -> float:
    """World height (m) of the resting object's top."""
    return float(info.object_start[2] + info.object_half_height)


def classify_effect(effect: Mapping[str, float], approach: float) -> Response | None:
    """Lifted > LIFT_THRESHOLD: grasp at the approach angle; else moved > MOVE_THRESHOLD:
    push in the travel direction; else None."""
    if effect["lift_height"] > LIFT_THRESHOLD:
        return None if math.isnan(approach) else Response("grasp", approach)
    if effect["push_distance"] > MOVE_THRESHOLD:
        return Response("push", float(effect["direction"]))
    return None


class Executor:
    """Executes joint trajectories on our robot in the default scene and reads the outcome.

    image_size: of the scene's renderer only (physics does not depend on it); physics: 'c'
    (C MuJoCo, float64) or 'mjx'; hand: how the hand is commanded (`HandRule`), the same for
    every trajectory it runs.
    """

    def __init__(self, image_size: int = 64, physics: str = "c", hand: HandRule = HandRule()):
        self.model, self.info = build_scene(scene_config("default", image_size))
        self.physics = physics
        self.hand = hand

    def with_hand(self, hand: HandRule) -> Executor:
        """The same executor (scene, physics) with another hand rule."""
        other = copy.copy(self)
        other.hand = hand
        return other

    @property
    def scene(self) -> SceneInfo:
        return self.info

    def run(self, joints: np.ndarray) -> list[Executed]:
        """joints [B, T, 7] (raw units: radians + hand opening) -> one Executed each (the hand
        commanded by self.hand)."""
        out = execute(self.model, self.info, self.hand.apply(joints), "self", self.physics)
        me = self.info.agents["self"]
        results = []
        for b in range(len(joints)):
            obj = np.asarray(out["object_pos"][b], np.float64)
            effect = dict(object_effect(obj, me.base_yaw))
            approach = approach_angle(
                out["ee_pose"][b][:, :3], obj[0], object_top(self.info), me.base_yaw
            )
            results.append(
                Executed(
                    classify_effect(effect, approach),
                    effect,
                    approach,
                    np.asarray(out["qpos"][b]),
                    np.asarray(out["joint"][b]),
                    obj.astype(np.float32),
                )
            )
        return results


def imitation_success(
    executed: Executed, observed_action: str, observed: Mapping[str, float]
) -> bool:
    """Whether an executed egocentric response imitates what the observed agent did: the same
    action (`repertoire_action`), the object moved (push) or lifted (grasp) at least
    IMITATION_MIN_EFFECT, along the observed direction within IMITATION_ANGLE_TOLERANCE.

    observed: the actor's measured outcome in ITS frame: 'direction' (the object's travel, for
    push / pull) or 'approach' (the hand's, for grasp), both rad.
    """
    r = executed.response
    action = repertoire_action(observed_action)
    if r is None or r.action != action:
        return False
    if action == "grasp":
        size, angle, target = (
            executed.effect["lift_height"],
            executed.approach,
            observed["approach"],
        )
    else:
        size, angle = executed.effect["push_distance"], executed.effect["direction"]
        target = observed["direction"]
    if math.isnan(angle) or math.isnan(target):
        return False
    return bool(
        size >= IMITATION_MIN_EFFECT and angle_between(angle, target) <= IMITATION_ANGLE_TOLERANCE
    )
