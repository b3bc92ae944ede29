"""UR5 arm and three-finger hand: kinematic constants, forward kinematics and MJCF fragments.

The published data were recorded on a UR5 (CB3) in CoppeliaSim (paper, Sec. 4; our fit of its
joint and end-effector files: UR5 DH 0.1 mm RMS, UR10 DH 37 mm; see envs/calibration.py). The
arm's bodies follow the manufacturer's Denavit-Hartenberg table: the body of joint i+1 sits at
(a_i, 0, d_i) in the body of joint i, rotated by alpha_i about x, and every joint turns about
its body's z axis. Joint angles are the published (CoppeliaSim) ones: DH angle = joint +
JOINT_OFFSETS (CoppeliaSim's UR5 stands upright at zero), baked into the body frames, so our
recorded joints and the published joint files share one convention.

Hand (flange frame: z = tool axis out of the flange, y = the hand's "up", x = its side): a palm
whose face is two vertical capsules (the pushing face), a thumb on +x and a finger pair on -x
(one above, one below the tool axis), each hinged at the palm's front edge about an axis
parallel to y, two rigid segments bent inward and a vertical pad capsule on the distal one's
inner side: splayed wide open at opening 0, as the published hand is, closing inward around the
object. The *hand opening* (0 = open, HAND_CLOSED = closed, metres) is a driver slide inside the
palm, the only actuated hand joint and the 7th recorded joint value; every finger hinge follows
it (angle = FINGER_GAIN * opening) through joint equality constraints. The tool centre point
(site ``<prefix>tcp``) is on the tool axis at the pads' depth where they meet the default
object's side: a grasped object's centre sits there.

Collision bits (contype / conaffinity, see assets/world.xml; `collision_bits`): the table, the
object, our robot and the other agent each have their own contype bit: no self-collision inside
one robot (its neighbouring housings overlap by design), every robot geom against the table and
the other robot, and the object against the hands only (COLLIDES_WITH says why). A robot's
shoulder housings (classes 'self_static' / 'other_static') move only about the vertical axis, at
a fixed height beside the table top, so they can meet nothing but the other robot; leaving out
their impossible pairs keeps MJX's collision work down. Collision geoms are capsules (MJX
collides capsules with planes, capsules and cylinders); the cylinders drawn are visual only.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

# Universal Robots UR5 (CB3), published DH parameters (metres, radians).
UR5_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
UR5_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
UR5_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
# DH angle = joint value + offset: CoppeliaSim's UR5 (the published data's joint zero).
JOINT_OFFSETS = (0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0)
# Published link masses (kg), links 1..6, and joint torque limits (N m).
UR5_MASS = (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879)
ARM_TORQUE = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
# Reflected rotor inertia (kg m^2): large gear ratios make these dominate the wrist dynamics and
# keep the stiff position servos stable at a few-millisecond time step.
ARM_ARMATURE = (2.0, 2.0, 1.0, 0.3, 0.3, 0.3)
ARM_KP = (6000.0, 6000.0, 3000.0, 800.0, 800.0, 800.0)

# Link geometry (metres): lateral offsets of the UR5's tubes along the joint axes (UR5 URDF:
# shoulder 0.13585, elbow -0.1197, their sum + the wrist's 0.093 = d4).
SHOULDER_OFFSET = 0.13585  # upper arm tube from the base axis, along the shoulder-lift axis
FOREARM_OFFSET = SHOULDER_OFFSET - 0.1197  # forearm tube, along the elbow axis


@dataclasses.dataclass(frozen=True)
class ArmShape:
    """Sizes of the arm's drawn and colliding shapes (metres): not its kinematics (the joints
    stay where UR5_D / UR5_A put them). housing_radius: joints 1..6; housing_length: each
    housing's span along its axis, scaled about the span's centre (1 = the span `_link_geoms`
    draws); the tubes' radii. The defaults: UR5e proportions (mujoco_menagerie); the scenes
    use ARM_SHAPE."""

    housing_radius: tuple[float, ...] = (0.06, 0.06, 0.055, 0.04, 0.04, 0.04)
    housing_length: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    upper_arm_radius: float = 0.05
    forearm_radius: float = 0.038

    def __post_init__(self):
        for name in ("housing_radius", "housing_length"):
            v = getattr(self, name)
            if len(v) != 6 or not all(0 < x < 1.5 for x in v):
                raise ValueError(f"ArmShape.{name} must be 6 numbers in (0, 1.5), got {v!r}")
        if not (0 < self.upper_arm_radius < 0.2 and 0 < self.forearm_radius < 0.2):
            raise ValueError("ArmShape tube radii must be in (0, 0.2) m")


# The shapes every scene is built with: ArmShape() (UR5e proportions, mujoco_menagerie) with
# the shoulder and elbow housings 8 % wider and the elbow and wrist housings 8 % longer, as the
# coordinate search by the published replay's robot IoU picked them at the calibrated camera
# (`python -m experiments.arm_shape --search=current`, docs/results/twin_arm_shape.md).
ARM_SHAPE = ArmShape(
    housing_radius=(0.0648, 0.0648, 0.0594, 0.04, 0.04, 0.04),
    housing_length=(1.0, 1.0, 1.08, 1.08, 1.08, 1.08),
)

# Hand geometry (metres, flange frame): a palm block, three fingers hinged at its front edge
# (a thumb on +x, a pair on -x above / below the tool axis), each two rigid segments bent inward,
# splayed wide open at opening 0 as the published hand is (~0.3 m tip to tip), closing inward
# about axes parallel to the hand's up (y) axis. A fingertip pad (a vertical capsule on the
# distal segment's inner side) is each finger's collision geom.
PALM_HALF = (0.055, 0.04, 0.026)  # visual palm block half sizes (x, y, z)
PALM_LENGTH = 0.055  # flange to the palm's pushing face (published: ~0.067 to its front)
PALM_PAD_RADIUS = 0.012  # the face: two vertical capsules at x = +-PALM_PAD_X
PALM_PAD_X = 0.022
PALM_PAD_HALF = 0.03
KNUCKLE_X = 0.042  # |x| of the finger hinges
KNUCKLE_Z = 0.05  # depth of the finger hinges
PROXIMAL_LENGTH = 0.07
DISTAL_LENGTH = 0.065
FINGER_SPLAY = 1.45  # rad from the tool axis, outward, of the proximal segment at opening 0
FINGER_BEND = 0.9  # rad the distal segment turns inward from the proximal one
FINGER_RADIUS = 0.012  # visual segments (the published fingers are broad)
PAD_RADIUS = 0.012  # fingertip pad: a vertical capsule, the finger's collision geom
PAD_HALF_LENGTH = 0.014
PAD_AT = 0.75  # the pad's centre along the distal segment (fraction)
FINGER_PAIR_Y = 0.028  # the -x pair sits this far above / below the tool axis
# (side along x, height along y) of fingers 1..3: the thumb on +x, the pair on -x.
FINGER_LAYOUT = ((1.0, 0.0), (-1.0, FINGER_PAIR_Y), (-1.0, -FINGER_PAIR_Y))
# The hand opening (the 7th recorded joint value, metres of a driver slide in the palm; 0 open,
# HAND_CLOSED closed) turns every finger by FINGER_GAIN * opening radians (joint equalities).
HAND_CLOSED = -0.1
FINGER_GAIN = 11.0  # rad per m: closed = 1.1 rad in from the splayed pose
HAND_KP = 3000.0  # N/m on the driver; the equality constraints share it over three fingers
FINGER_ARMATURE = 2.0  # kg on the driver: a stiff, high-ratio drive (light fingers bounce off)
HAND_FORCE = 60.0


def pad_point(opening, side: float = 1.0) -> np.ndarray:
    """(x, z) [..., 2] in the flange frame of a finger pad's centre at hand opening(s)."""
    phi = FINGER_SPLAY + FINGER_GAIN * np.asarray(opening, np.float64)
    psi = phi - FINGER_BEND
    x = KNUCKLE_X + PROXIMAL_LENGTH * np.sin(phi) + PAD_AT * DISTAL_LENGTH * np.sin(psi)
    z = KNUCKLE_Z + PROXIMAL_LENGTH * np.cos(phi) + PAD_AT * DISTAL_LENGTH * np.cos(psi)
    # the pad sits on the segment's inner side
    x, z = x - PAD_RADIUS * 0.5 * np.cos(psi), z + PAD_RADIUS * 0.5 * np.sin(psi)
    return np.stack([side * x, z], -1)


def opening_for_pad_x(x: float) -> float:
    """The hand opening whose pads' centres are |x| from the tool axis (clipped to the range)."""
    grid = np.linspace(HAND_CLOSED, 0.0, 2001)
    px = pad_point(grid)[:, 0]  # increasing in the opening
    return float(np.interp(x, px, grid, left=HAND_CLOSED, right=0.0))


# The TCP: on the tool axis at the pads' depth where they meet the default object's side.
TCP_OFFSET = float(pad_point(opening_for_pad_x(0.0557 + PAD_RADIUS))[1])
PUSH_OFFSET = PALM_LENGTH + PALM_PAD_RADIUS  # flange to the pushing face's front

# Floating hand (variants without the other agent's arm): x, y, z slides and a yaw hinge.
FLOAT_KP = (3000.0, 3000.0, 3000.0, 300.0)
FLOAT_ARMATURE = (1.0, 1.0, 1.0, 0.1)

# Colours of the published frames' robot (sRGB 0..1): light grey tubes, dark grey housings
# with light blue caps, a white hand.
GREY = "0.78 0.78 0.79 1"
DARK_GREY = "0.457 0.464 0.466 1"
BLUE = "0.433 0.594 0.676 1"
WHITE = "0.955 0.98 0.96 1"

ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
FLOAT_JOINTS = ("hand_x", "hand_y", "hand_z", "hand_yaw")
HAND_JOINT = "hand_opening"  # the driver slide: the recorded hand opening
FINGER_JOINTS = ("finger_1", "finger_2", "finger_3")  # hinges following it
FINGER_GEOMS = ("finger_1_geom", "finger_2_geom", "finger_3_geom")
PALM_GEOMS = ("palm_left", "palm_right")
# contype bit of each collision class, and the classes it collides with (pairs collide when
# one's contype meets the other's conaffinity).
COLLISION_BITS = {"table": 1, "object": 2, "self": 4, "other": 8, "self_static": 16,
                  "other_static": 32, "self_arm": 64, "other_arm": 128}  # fmt: skip
# The object meets a robot's hand (class 'self' / 'other'), not its arm links ('*_arm'): in the
# published grasps pointing back at the base the forearm passes through the object's place
# (replaying the published joints puts our elbow housing up to 68 mm into it in 13 of the 50
# grasps) while the object lifts straight up, so the published scene did not collide them.
COLLIDES_WITH = {
    "table": ("self", "other", "self_arm", "other_arm"),
    "object": ("table", "self", "other"),
    "self": ("table", "object", "other", "other_arm", "other_static"),
    "other": ("table", "object", "self", "self_arm", "self_static"),
    "self_arm": ("table", "other", "other_arm", "other_static"),
    "other_arm": ("table", "self", "self_arm", "self_static"),
    "self_static": ("other", "other_arm"),
    "other_static": ("self", "self_arm"),
}


def collision_bits(name: str) -> tuple[int, int]:
    """(contype, conaffinity) of collision class `name` (a COLLISION_BITS key)."""
    return COLLISION_BITS[name], sum(COLLISION_BITS[c] for c in COLLIDES_WITH[name])


def _f(values) -> str:
    """Formats numbers for MJCF attributes."""
    return " ".join(f"{float(v):.6g}" for v in np.atleast_1d(values))


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by `yaw` about world z."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _rx_quat(alpha: float) -> np.ndarray:
    return np.array([math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0])


def quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (w, x, y, z)."""
    w1, x1, y1, z1 = p
    w2, x2, y2, z2 = q
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def dh_transform(theta, d: float, a: float, alpha: float) -> np.ndarray:
    """DH transforms [..., 4, 4] (Rz(theta) Tz(d) Tx(a) Rx(alpha)) for angles theta [...]."""
    theta = np.asarray(theta, np.float64)
    c, s = np.cos(theta), np.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    out = np.zeros((*theta.shape, 4, 4))
    out[..., 0, :] = np.stack([c, -s * ca, s * sa, a * c], -1)
    out[..., 1, :] = np.stack([s, c * ca, -c * sa, a * s], -1)
    out[..., 2, 1], out[..., 2, 2], out[..., 2, 3], out[..., 3, 3] = sa, ca, d, 1.0
    return out


UR10_D = (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922)  # for comparison only (the README's old arm)
UR10_A = (0.0, -0.612, -0.5723, 0.0, 0.0, 0.0)


def flange_transform(q: np.ndarray, d=UR5_D, a=UR5_A) -> np.ndarray:
    """Flange poses [N, 4, 4] in the base frame for arm joints q [N, 6] (published convention);
    d, a: DH lengths (default the UR5's)."""
    q = np.atleast_2d(np.asarray(q, np.float64))
    t = np.broadcast_to(np.eye(4), (len(q), 4, 4)).copy()
    for i in range(6):
        t = t @ dh_transform(q[:, i] + JOINT_OFFSETS[i], d[i], a[i], UR5_ALPHA[i])
    return t


def _cylinder_inertial(mass: float, radius: float, length: float, axis: int, pos) -> str:
    """<inertial> of a solid cylinder of given axis (0=x, 2=z) centred at `pos`."""
    i_axis = 0.5 * mass * radius**2
    i_perp = mass * (3 * radius**2 + length**2) / 12.0
    diag = [i_perp, i_perp, i_perp]
    diag[axis] = i_axis
    return f'<inertial pos="{_f(pos)}" mass="{mass:.6g}" diaginertia="{_f(diag)}"/>'


def _vis(kind: str, fromto, radius: float, rgba: str) -> str:
    return (
        f'<geom class="visual" type="{kind}" fromto="{_f(fromto)}" size="{radius:.6g}"'
        f' rgba="{rgba}"/>'
    )


def _col(name: str, cls: str, fromto, radius: float) -> str:
    """An invisible collision capsule of class `cls` ('self' or 'other')."""
    contype, conaffinity = collision_bits(cls)
    return (
        f'<geom name="{name}" type="capsule" fromto="{_f(fromto)}" size="{radius:.6g}"'
        f' contype="{contype}" conaffinity="{conaffinity}" group="3" density="0" rgba="0 0 0 0"/>'
    )


def _housing(axis_from, axis_to, radius: float, length: float = 1.0) -> str:
    """A joint housing: dark cylinder between two points on its axis, blue caps at both ends.

    (Rounded housings with one cap, as the published ones look, were measured against these on
    the published replay and lost: robot IoU 0.755-0.760 against 0.773, see
    docs/results/twin.md.)"""
    p, q = np.asarray(axis_from, float), np.asarray(axis_to, float)
    mid, half = (p + q) / 2, (q - p) / 2 * length  # `length` scales the span about its centre
    p, q = mid - half, mid + half
    u = (q - p) / np.linalg.norm(q - p)
    cap = 0.02
    return (
        _vis("cylinder", np.r_[p + cap * u, q - cap * u], radius, DARK_GREY)
        + _vis("cylinder", np.r_[p, p + cap * u], radius * 0.97, BLUE)
        + _vis("cylinder", np.r_[q - cap * u, q], radius * 0.97, BLUE)
    )


def palm_centre_depth(radius: float) -> float:
    """Flange to the centre of an upright cylinder of `radius` pressed against the palm's face,
    along the tool axis: the face is two pads at x = +-PALM_PAD_X, so the cylinder sits between
    them, deeper than the pads' front (a push plan must aim the centre, not the surface)."""
    face = PALM_LENGTH - PALM_PAD_RADIUS
    reach = radius + PALM_PAD_RADIUS
    return face + math.sqrt(max(reach**2 - PALM_PAD_X**2, 0.0))


def _finger_xml(prefix: str, k: int, side: float, y: float, contype: int, conaffinity: int) -> str:
    """Finger k's body, hinged at the palm's front edge, in its open (splayed) pose."""
    phi, psi = FINGER_SPLAY, FINGER_SPLAY - FINGER_BEND
    mid = (side * PROXIMAL_LENGTH * math.sin(phi), 0, PROXIMAL_LENGTH * math.cos(phi))
    tip = (
        mid[0] + side * DISTAL_LENGTH * math.sin(psi),
        0,
        mid[2] + DISTAL_LENGTH * math.cos(psi),
    )
    px, pz = pad_point(0.0, side)
    pad = (px - side * KNUCKLE_X, pz - KNUCKLE_Z)
    return (
        f'<body name="{prefix}finger_{k + 1}" pos="{_f((side * KNUCKLE_X, y, KNUCKLE_Z))}"'
        ' gravcomp="1">'
        f'<joint name="{prefix}{FINGER_JOINTS[k]}" type="hinge" axis="{_f((0, side, 0))}"'
        f' range="{FINGER_GAIN * HAND_CLOSED:.6g} 0" armature="0.002" damping="0.05"/>'
        + _vis("sphere", (0, 0, 0, 0, 0, 0), FINGER_RADIUS * 1.25, WHITE).replace(
            'fromto="0 0 0 0 0 0"', 'pos="0 0 0"'
        )
        + _vis("capsule", (0, 0, 0, *mid), FINGER_RADIUS, WHITE)
        + _vis("capsule", (*mid, *tip), FINGER_RADIUS * 0.85, WHITE)
        + f'<geom name="{prefix}{FINGER_GEOMS[k]}" type="capsule"'
        f' fromto="{_f((pad[0], -PAD_HALF_LENGTH, pad[1], pad[0], PAD_HALF_LENGTH, pad[1]))}"'
        f' size="{PAD_RADIUS:.6g}" mass="0.1" contype="{contype}"'
        f' conaffinity="{conaffinity}" rgba="{WHITE}" friction="1.0 0.005 0.0001"/>'
        "</body>"
    )


def hand_body_xml(prefix: str, cls: str) -> str:
    """Body contents of the hand in the flange frame (tool axis = +z, hand up = +y)."""
    contype, conaffinity = collision_bits(cls)
    face = PALM_LENGTH - PALM_PAD_RADIUS
    hx, hy, hz = PALM_HALF
    parts = [
        f'<site name="{prefix}tcp" pos="0 0 {TCP_OFFSET:.6g}" size="0.005" group="4"/>',
        _cylinder_inertial(1.0, 0.05, PALM_LENGTH, 2, (0, 0, PALM_LENGTH / 2)),
        _vis("cylinder", (0, 0, 0, 0, 0, 0.02), 0.04, DARK_GREY),  # tool flange / coupling
        f'<geom class="visual" type="box" pos="0 0 {face - hz:.6g}" size="{_f((hx, hy, hz))}"'
        f' rgba="{WHITE}"/>',
        # the driver slide: no geometry, its value is the hand opening
        f'<body name="{prefix}hand_drive" gravcomp="1">'
        f'<joint name="{prefix}{HAND_JOINT}" type="slide" axis="1 0 0"'
        f' range="{HAND_CLOSED:.6g} 0" armature="{FINGER_ARMATURE:.6g}" damping="5"/>'
        '<inertial pos="0 0 0" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/></body>',
    ]
    for name, x in zip(PALM_GEOMS, (-PALM_PAD_X, PALM_PAD_X), strict=True):
        parts.append(
            f'<geom name="{prefix}{name}" type="capsule" size="{PALM_PAD_RADIUS:.6g}"'
            f' fromto="{_f((x, -PALM_PAD_HALF, face, x, PALM_PAD_HALF, face))}"'
            f' contype="{contype}" conaffinity="{conaffinity}" rgba="{WHITE}"'
            ' friction="0.3 0.005 0.0001"/>'
        )
    for k, (side, y) in enumerate(FINGER_LAYOUT):
        parts.append(_finger_xml(prefix, k, side, y, contype, conaffinity))
    return "".join(parts)


def _link_geoms(prefix: str, cls: str, shape: ArmShape) -> list[str]:
    """Visual and collision geoms of links 1..6, each in the body frame of its joint."""
    d, a, r, n = UR5_D, UR5_A, shape.housing_radius, shape.housing_length
    s, f = SHOULDER_OFFSET, FOREARM_OFFSET
    upper, fore = shape.upper_arm_radius, shape.forearm_radius
    static, arm = f"{cls}_static", f"{cls}_arm"
    col = lambda i, k, fromto, radius, c=arm: _col(f"{prefix}link_{i}_col{k}", c, fromto, radius)
    return [
        # 1: shoulder pan housing, vertical, up to the shoulder-lift axis.
        _housing((0, 0, 0.0), (0, 0, d[0] + r[1] * 0.9), r[0], n[0])
        + col(1, 0, (0, 0, 0.075, 0, 0, d[0]), r[0], static),
        # 2: shoulder-lift housing along its axis, upper arm tube at the lateral offset.
        _housing((0, 0, -r[1] * 0.9), (0, 0, s + r[1] * 0.9), r[1], n[1])
        + _vis("cylinder", (0, 0, s, a[1], 0, s), upper, GREY)
        + col(2, 0, (0, 0, 0.0, 0, 0, s), r[1], static)
        + col(2, 1, (-0.05, 0, s, a[1] + 0.05, 0, s), upper),
        # 3: elbow housing spanning both tube offsets, forearm tube.
        _housing((0, 0, f - 0.3 * r[2]), (0, 0, s + 0.6 * r[2]), r[2], n[2])
        + _vis("cylinder", (0, 0, f, a[2], 0, f), fore, GREY)
        + col(3, 0, (0, 0, f, 0, 0, s), r[2])
        + col(3, 1, (-0.05, 0, f, a[2] + 0.05, 0, f), fore),
        # 4: wrist 1 housing along its axis, from the forearm to the wrist-2 axis.
        _housing((0, 0, f - r[3]), (0, 0, d[3] + r[3]), r[3], n[3])
        + col(4, 0, (0, 0, f, 0, 0, d[3]), r[3]),
        # 5: wrist 2 housing along its axis, up to the wrist-3 axis.
        _housing((0, 0, -r[4]), (0, 0, d[4] + r[4] * 0.3), r[4], n[4])
        + col(5, 0, (0, 0, 0.0, 0, 0, d[4]), r[4]),
        # 6: wrist 3 housing along the tool axis, up to the flange.
        _housing((0, 0, -r[5] * 0.6), (0, 0, d[5]), r[5], n[5])
        + col(6, 0, (0, 0, 0.0, 0, 0, d[5]), r[5]),
    ]


def arm_xml(
    prefix: str, base_pos, base_yaw: float, cls: str = "self", shape: ArmShape = ARM_SHAPE
) -> str:
    """Worldbody fragment: UR5 on its base at `base_pos` (on the table), facing `base_yaw`.

    At zero base yaw the DH base frame is the world's (x forward, z up). cls: collision class;
    shape: the links' sizes.
    """
    d, a, alpha = UR5_D, UR5_A, UR5_ALPHA
    body = (
        f'<body name="{prefix}base" pos="{_f(base_pos)}" quat="{_f(yaw_quat(base_yaw))}">'
        + _vis("cylinder", (0, 0, 0, 0, 0, 0.012), 0.075, BLUE)
        + _vis("cylinder", (0, 0, 0.012, 0, 0, 0.03), 0.07, DARK_GREY)
    )
    link_geoms = _link_geoms(prefix, cls, shape)
    link_len = (d[0], abs(a[1]), abs(a[2]), d[3], d[4], d[5])
    pos, frame = (0.0, 0.0, 0.0), np.array([1.0, 0, 0, 0])
    for i, joint in enumerate(ARM_JOINTS):
        quat = quat_mul(frame, yaw_quat(JOINT_OFFSETS[i]))  # joint zero = CoppeliaSim's
        axis_com = 0 if a[i] != 0 else 2
        com = (a[i] / 2, 0, 0) if a[i] != 0 else (0, 0, d[i] / 2)
        body += (
            f'<body name="{prefix}link_{i + 1}" pos="{_f(pos)}" quat="{_f(quat)}" gravcomp="1">'
            f'<joint name="{prefix}{joint}" type="hinge" axis="0 0 1" range="-6.2832 6.2832"'
            f' armature="{ARM_ARMATURE[i]:.6g}" damping="1"/>'
            + _cylinder_inertial(UR5_MASS[i], 0.05, link_len[i], axis_com, com)
            + link_geoms[i]
        )
        pos, frame = (a[i], 0.0, d[i]), _rx_quat(alpha[i])
    hand = (
        f'<body name="{prefix}hand" pos="{_f(pos)}" quat="{_f(frame)}" gravcomp="1">'
        + hand_body_xml(prefix, cls)
        + "</body>"
    )
    return body + hand + "</body>" * len(ARM_JOINTS) + "</body>"


def base_only_xml(prefix: str, base_pos, base_yaw: float, shape: ArmShape = ARM_SHAPE) -> str:
    """Worldbody fragment: the robot's base and shoulder column alone (no arm links)."""
    return (
        f'<body name="{prefix}base" pos="{_f(base_pos)}" quat="{_f(yaw_quat(base_yaw))}">'
        + _vis("cylinder", (0, 0, 0, 0, 0, 0.012), 0.075, BLUE)
        + _vis("cylinder", (0, 0, 0.012, 0, 0, 0.03), 0.07, DARK_GREY)
        + _housing((0, 0, 0.03), (0, 0, UR5_D[0] + 0.054), shape.housing_radius[0])
        + "</body>"
    )


def horizontal_hand_quat(yaw: float) -> np.ndarray:
    """Quaternion of the flange frame of a horizontal hand: tool axis (z) along world yaw
    `yaw`, hand up (y) = world up."""
    # Rz(yaw) * R0, R0 maps flange z -> world x, flange y -> world z, flange x -> world y.
    r0 = np.array([0.5, 0.5, 0.5, 0.5])
    return quat_mul(yaw_quat(yaw), r0)


def floating_hand_xml(prefix: str, tcp_home, yaw_home: float, cls: str = "other") -> str:
    """Worldbody fragment: the hand alone, moved by x/y/z slides and a yaw hinge at its TCP.

    At zero joint values the TCP is at `tcp_home` with the hand horizontal, pointing along world
    yaw `yaw_home`. Joint values are displacements of the TCP in world axes and the yaw change.
    """
    slides = "".join(
        f'<joint name="{prefix}{name}" type="slide" axis="{axis}" armature="{arm:.6g}"'
        f' damping="5" range="-1.5 1.5"/>'
        for name, axis, arm in zip(
            FLOAT_JOINTS[:3], ("1 0 0", "0 1 0", "0 0 1"), FLOAT_ARMATURE[:3], strict=True
        )
    )
    yaw = (
        f'<joint name="{prefix}{FLOAT_JOINTS[3]}" type="hinge" axis="0 0 1"'
        f' armature="{FLOAT_ARMATURE[3]:.6g}" damping="1" range="-6.2832 6.2832"/>'
    )
    c, s = math.cos(yaw_home), math.sin(yaw_home)
    flange = (-TCP_OFFSET * c, -TCP_OFFSET * s, 0.0)  # the TCP is TCP_OFFSET along the tool axis
    return (
        f'<body name="{prefix}mount" pos="{_f(tcp_home)}" gravcomp="1">'
        + slides
        + yaw
        + '<inertial pos="0 0 0" mass="0.2" diaginertia="1e-3 1e-3 1e-3"/>'
        + f'<body name="{prefix}hand" pos="{_f(flange)}"'
        f' quat="{_f(horizontal_hand_quat(yaw_home))}" gravcomp="1">'
        + hand_body_xml(prefix, cls)
        + "</body></body>"
    )


def hand_equality_xml(prefix: str) -> str:
    """Every finger hinge follows the driver: angle = FINGER_GAIN * opening."""
    drive = f"{prefix}{HAND_JOINT}"
    return "".join(
        f'<joint joint1="{prefix}{j}" joint2="{drive}" polycoef="0 {FINGER_GAIN:.6g} 0 0 0"'
        ' solref="0.01 1"/>'
        for j in FINGER_JOINTS
    )


def hand_actuator_xml(prefix: str) -> str:
    return (
        f'<position name="{prefix}hand" joint="{prefix}{HAND_JOINT}" kp="{HAND_KP:.6g}"'
        f' dampratio="1" ctrlrange="{HAND_CLOSED:.6g} 0" forcerange="-{HAND_FORCE:.6g}'
        f' {HAND_FORCE:.6g}"/>'
    )


def arm_actuator_xml(prefix: str) -> str:
    """Position servos on the six arm joints, critically damped, then the hand servo."""
    arm = "".join(
        f'<position name="{prefix}{j}" joint="{prefix}{j}" kp="{kp:.6g}" dampratio="1"'
        f' ctrlrange="-6.2832 6.2832" forcerange="-{tau:.6g} {tau:.6g}"/>'
        for j, kp, tau in zip(ARM_JOINTS, ARM_KP, ARM_TORQUE, strict=True)
    )
    return arm + hand_actuator_xml(prefix)


def floating_actuator_xml(prefix: str) -> str:
    """Position servos on the floating hand's slides and yaw hinge, then the hand servo."""
    act = "".join(
        f'<position name="{prefix}{j}" joint="{prefix}{j}" kp="{kp:.6g}" dampratio="1"'
        f' ctrlrange="-6.2832 6.2832" forcerange="-200 200"/>'
        for j, kp in zip(FLOAT_JOINTS, FLOAT_KP, strict=True)
    )
    return act + hand_actuator_xml(prefix)
