"""UR10 arm and three-finger gripper: kinematic constants and MJCF fragments.

The arm's bodies follow the manufacturer's Denavit-Hartenberg table exactly: the body of joint
i+1 sits at (a_i, 0, d_i) in the body of joint i, rotated by alpha_i about x, and every joint turns
about its body's z axis. MuJoCo joint angles are therefore the DH angles themselves (no offsets).

The gripper has three fingers at 60, 180 and 300 degrees around the tool axis, each on a radial
slide, each ending in a pad (a capsule lying across the finger) that is its collision geometry.
Finger 1 is the only actuated one; fingers 2 and 3 follow it through joint equality constraints,
so one value, the *hand opening* (0 = fully open, HAND_CLOSED = closed, in metres of radial
travel), drives the hand. It is the 7th recorded joint value.

Frames: the tool frame (site ``<prefix>tcp``) has z along the approach direction (out of the
flange), x along the hand's "forward" direction (between the two fingers at +-60 degrees).

Collision bits (see assets/world.xml): fingers have contype 0 / conaffinity 1, everything else on
a robot collides with nothing, so the only robot contacts are finger-object contacts.
"""

from __future__ import annotations

import math

import numpy as np

# Universal Robots UR10, published DH parameters (metres, radians).
UR10_D = (0.1273, 0.0, 0.0, 0.163941, 0.1157, 0.0922)
UR10_A = (0.0, -0.612, -0.5723, 0.0, 0.0, 0.0)
UR10_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
# Published link masses (kg), links 1..6.
UR10_MASS = (7.1, 12.7, 4.27, 2.0, 2.0, 0.365)
# Reflected rotor inertia (kg m^2): large gear ratios make these dominate the wrist dynamics and
# keep the stiff position servos stable at a few-millisecond time step.
ARM_ARMATURE = (2.0, 2.0, 1.0, 0.3, 0.3, 0.3)
ARM_KP = (6000.0, 6000.0, 3000.0, 800.0, 800.0, 800.0)
ARM_TORQUE = (330.0, 330.0, 150.0, 56.0, 56.0, 56.0)

# Gripper geometry (metres).
PALM_RADIUS = 0.05
PALM_LENGTH = 0.06  # flange to finger roots along the tool axis
FINGER_LENGTH = 0.08  # finger root to fingertip
FINGER_RADIUS = 0.008  # visual finger
PAD_RADIUS = 0.012  # fingertip pad: a capsule across the finger, the finger's only collision geom
PAD_HALF_LENGTH = 0.025  # a flat-ish pushing face, so a single finger pushes the object stably
FINGER_OPEN_RADIUS = 0.12  # radial finger position at opening 0
FINGER_ANGLES = (math.pi / 3, math.pi, 5 * math.pi / 3)
HAND_CLOSED = -0.09  # opening at the closed end of the slide
HAND_KP = 3000.0  # N/m on the driver finger; the equality constraints share it over three
FINGER_ARMATURE = 2.0  # kg: a stiff, high-ratio finger drive (light fingers bounce off the object)
HAND_FORCE = 60.0
TCP_OFFSET = PALM_LENGTH + FINGER_LENGTH  # flange to tool centre point (fingertips)

# Floating hand (variants without the other agent's arm): x, y, z slides and a yaw hinge.
FLOAT_KP = (3000.0, 3000.0, 3000.0, 300.0)
FLOAT_ARMATURE = (1.0, 1.0, 1.0, 0.1)

GREY = "0.62 0.64 0.66 1"
DARK_GREY = "0.35 0.36 0.38 1"
BLUE = "0.35 0.65 0.85 1"
WHITE = "0.93 0.93 0.93 1"

ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
FLOAT_JOINTS = ("hand_x", "hand_y", "hand_z", "hand_yaw")
FINGER_JOINTS = ("finger_1", "finger_2", "finger_3")
FINGER_GEOMS = ("finger_1_geom", "finger_2_geom", "finger_3_geom")


def _f(values) -> str:
    """Formats numbers for MJCF attributes."""
    return " ".join(f"{float(v):.6g}" for v in np.atleast_1d(values))


def yaw_quat(yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by `yaw` about world z."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _rx_quat(alpha: float) -> np.ndarray:
    return np.array([math.cos(alpha / 2), math.sin(alpha / 2), 0.0, 0.0])


def _cylinder_inertial(mass: float, radius: float, length: float, axis: int, pos) -> str:
    """<inertial> of a solid cylinder of given axis (0=x, 2=z) centred at `pos`."""
    i_axis = 0.5 * mass * radius**2
    i_perp = mass * (3 * radius**2 + length**2) / 12.0
    diag = [i_perp, i_perp, i_perp]
    diag[axis] = i_axis
    return f'<inertial pos="{_f(pos)}" mass="{mass:.6g}" diaginertia="{_f(diag)}"/>'


def _vis_cyl(fromto, radius: float, rgba: str) -> str:
    return (
        f'<geom class="visual" type="cylinder" fromto="{_f(fromto)}" size="{radius:.6g}"'
        f' rgba="{rgba}"/>'
    )


def _vis_capsule(fromto, radius: float, rgba: str) -> str:
    return (
        f'<geom class="visual" type="capsule" fromto="{_f(fromto)}" size="{radius:.6g}"'
        f' rgba="{rgba}"/>'
    )


def hand_body_xml(prefix: str) -> str:
    """Body contents of the gripper in the flange frame (tool axis = +z)."""
    parts = [
        f'<site name="{prefix}tcp" pos="0 0 {TCP_OFFSET:.6g}" size="0.005" group="4"/>',
        _cylinder_inertial(1.0, PALM_RADIUS, PALM_LENGTH, 2, (0, 0, PALM_LENGTH / 2)),
        _vis_cyl((0, 0, 0, 0, 0, PALM_LENGTH * 0.7), PALM_RADIUS, WHITE),
        _vis_cyl((0, 0, PALM_LENGTH * 0.7, 0, 0, PALM_LENGTH), PALM_RADIUS * 0.8, DARK_GREY),
    ]
    for k, (angle, joint, geom) in enumerate(
        zip(FINGER_ANGLES, FINGER_JOINTS, FINGER_GEOMS, strict=True)
    ):
        c, s = math.cos(angle), math.sin(angle)
        # Rail the finger slides on (visual only).
        parts.append(
            '<geom class="visual" type="box" size="0.07 0.012 0.008"'
            f' pos="{_f((0.07 * c, 0.07 * s, PALM_LENGTH - 0.008))}"'
            f' quat="{_f(yaw_quat(angle))}" rgba="{WHITE}"/>'
        )
        pos = (FINGER_OPEN_RADIUS * c, FINGER_OPEN_RADIUS * s, PALM_LENGTH)
        pad_z = FINGER_LENGTH - PAD_RADIUS
        tangent = np.array([-s, c, 0.0]) * PAD_HALF_LENGTH
        parts.append(
            f'<body name="{prefix}finger_{k + 1}" pos="{_f(pos)}" gravcomp="1">'
            f'<joint name="{prefix}{joint}" type="slide" axis="{_f((c, s, 0))}"'
            f' range="{HAND_CLOSED:.6g} 0" armature="{FINGER_ARMATURE:.6g}" damping="5"/>'
            + _vis_cyl((0, 0, 0, 0, 0, pad_z), FINGER_RADIUS, WHITE)
            + f'<geom name="{prefix}{geom}" class="finger" type="capsule"'
            f' fromto="{_f(np.concatenate([-tangent, tangent]) + [0, 0, pad_z] * 2)}"'
            f' size="{PAD_RADIUS:.6g}" mass="0.1" rgba="{WHITE}"/>'
            "</body>"
        )
    return "".join(parts)


def arm_xml(prefix: str, base_pos, base_yaw: float) -> str:
    """Worldbody fragment: UR10 on its base at `base_pos` (on the table), facing `base_yaw`."""
    d, a, alpha = UR10_D, UR10_A, UR10_ALPHA
    base = (
        f'<body name="{prefix}base" pos="{_f(base_pos)}" quat="{_f(yaw_quat(base_yaw))}">'
        + _vis_cyl((0, 0, 0, 0, 0, 0.06), 0.085, DARK_GREY)
        + _vis_cyl((0, 0, 0.06, 0, 0, 0.085), 0.075, BLUE)
    )
    # Visual geometry of each link, in the frame of the body whose joint drives it.
    link_vis = [
        _vis_cyl((0, 0, 0.05, 0, 0, d[0] - 0.05), 0.065, GREY)
        + _vis_cyl((0, 0.075, d[0], 0, -0.075, d[0]), 0.066, BLUE),
        _vis_capsule((0, 0, 0.0, a[1], 0, 0.0), 0.045, GREY)
        + _vis_cyl((a[1], 0, -0.06, a[1], 0, 0.075), 0.058, BLUE),
        _vis_capsule((0, 0, 0, a[2], 0, 0), 0.036, GREY)
        + _vis_cyl((a[2], 0, -0.02, a[2], 0, 0.06), 0.045, BLUE),
        _vis_cyl((0, 0, 0.035, 0, 0, d[3] + 0.04), 0.043, BLUE),
        _vis_cyl((0, 0, 0.0, 0, 0, d[4] + 0.04), 0.043, BLUE),
        _vis_cyl((0, 0, 0.0, 0, 0, d[5] - 0.01), 0.04, DARK_GREY),
    ]
    link_len = (d[0], abs(a[1]), abs(a[2]), d[3], d[4], d[5])
    body = ""
    pos, quat = (0.0, 0.0, 0.0), np.array([1.0, 0, 0, 0])
    for i, joint in enumerate(ARM_JOINTS):
        axis_com = 0 if a[i] != 0 else 2
        com = (a[i] / 2, 0, 0) if a[i] != 0 else (0, 0, d[i] / 2)
        body += (
            f'<body name="{prefix}link_{i + 1}" pos="{_f(pos)}" quat="{_f(quat)}" gravcomp="1">'
            f'<joint name="{prefix}{joint}" type="hinge" axis="0 0 1" range="-6.2832 6.2832"'
            f' armature="{ARM_ARMATURE[i]:.6g}" damping="1"/>'
            + _cylinder_inertial(UR10_MASS[i], 0.06, link_len[i], axis_com, com)
            + link_vis[i]
        )
        pos, quat = (a[i], 0.0, d[i]), _rx_quat(alpha[i])
    hand = (
        f'<body name="{prefix}hand" pos="{_f(pos)}" quat="{_f(quat)}" gravcomp="1">'
        + hand_body_xml(prefix)
        + "</body>"
    )
    return base + body + hand + "</body>" * len(ARM_JOINTS) + "</body>"


def base_only_xml(prefix: str, base_pos, base_yaw: float) -> str:
    """Worldbody fragment: the robot's base and shoulder column alone (no arm links)."""
    return (
        f'<body name="{prefix}base" pos="{_f(base_pos)}" quat="{_f(yaw_quat(base_yaw))}">'
        + _vis_cyl((0, 0, 0, 0, 0, 0.06), 0.085, DARK_GREY)
        + _vis_cyl((0, 0, 0.06, 0, 0, 0.085), 0.075, BLUE)
        + _vis_cyl((0, 0, 0.05, 0, 0, UR10_D[0] - 0.06), 0.075, GREY)
        + "</body>"
    )


def floating_hand_xml(prefix: str, tcp_home, yaw_home: float) -> str:
    """Worldbody fragment: the gripper alone, moved by x/y/z slides and a yaw hinge at its TCP.

    At zero joint values the TCP is at `tcp_home`, pointing down, with the hand's forward axis
    at world yaw `yaw_home`. Joint values are displacements of the TCP in world axes and the
    yaw change.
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
    # Flange above the TCP, tool axis pointing down: rotate by pi about x, then yaw.
    hand_quat = _quat_mul(yaw_quat(yaw_home), np.array([0.0, 1.0, 0.0, 0.0]))
    return (
        f'<body name="{prefix}mount" pos="{_f(tcp_home)}" gravcomp="1">'
        + slides
        + yaw
        + '<inertial pos="0 0 0" mass="0.2" diaginertia="1e-3 1e-3 1e-3"/>'
        + f'<body name="{prefix}hand" pos="0 0 {TCP_OFFSET:.6g}" quat="{_f(hand_quat)}"'
        ' gravcomp="1">' + hand_body_xml(prefix) + "</body></body>"
    )


def _quat_mul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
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


def hand_equality_xml(prefix: str) -> str:
    """Fingers 2 and 3 follow finger 1 (q_k = q_1)."""
    j1 = f"{prefix}{FINGER_JOINTS[0]}"
    return "".join(
        f'<joint joint1="{prefix}{j}" joint2="{j1}" polycoef="0 1 0 0 0" solref="0.01 1"/>'
        for j in FINGER_JOINTS[1:]
    )


def hand_actuator_xml(prefix: str) -> str:
    return (
        f'<position name="{prefix}hand" joint="{prefix}{FINGER_JOINTS[0]}" kp="{HAND_KP:.6g}"'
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
