"""Damped least squares inverse kinematics on MuJoCo Jacobians.

The update is written once (`dls_step`, `pose_error`) for any array module, then driven either by
C MuJoCo (`solve_ik`, numpy, used to plan episodes) or by MJX (`solve_ik_mjx`, jit/vmap-able).
Targets are a site's world position and rotation matrix; only the listed dofs move.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import import_mjx

mjx = import_mjx()

DEFAULT_DAMPING = 1e-2
ROTATION_WEIGHT = 0.5  # metres per radian: trades orientation against position error


def pose_error(pos, mat, target_pos, target_mat, xp: Any = np):
    """Stacked [position; weighted rotation] error [6] taking (pos [3], mat [3,3]) to the target.

    The rotation part is 0.5 * sum_i mat[:, i] x target_mat[:, i], the usual small-angle error,
    which is exact in direction and monotone in angle up to 90 degrees.
    """
    rot = 0.5 * xp.sum(xp.cross(mat.T, target_mat.T), axis=0)
    return xp.concatenate([target_pos - pos, ROTATION_WEIGHT * rot])


def dls_step(jac_pos, jac_rot, err, damping: float = DEFAULT_DAMPING, xp: Any = np):
    """Joint update dq [n] = J^T (J J^T + damping^2 I)^-1 err, J = [jac_pos; w jac_rot] [6, n]."""
    jac = xp.concatenate([jac_pos, ROTATION_WEIGHT * jac_rot], axis=0)
    lhs = jac @ jac.T + (damping**2) * xp.eye(6)
    return jac.T @ xp.linalg.solve(lhs, err)


def solve_ik(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    site_id: int,
    qpos_adr: Sequence[int],
    dof_adr: Sequence[int],
    target_pos: np.ndarray,
    target_mat: np.ndarray,
    q_init: np.ndarray,
    max_iters: int = 50,
    tol: float = 1e-5,
    damping: float = DEFAULT_DAMPING,
) -> tuple[np.ndarray, float]:
    """Joint values [n] of the `qpos_adr` joints putting site `site_id` at the target pose.

    Uses `data` as scratch (its other qpos entries fix the rest of the model). Returns the solution
    and the final error norm (metres, rotation weighted by ROTATION_WEIGHT).
    """
    qpos_adr, dof_adr = np.asarray(qpos_adr), np.asarray(dof_adr)
    q = np.array(q_init, dtype=np.float64)
    jac_pos = np.zeros((3, model.nv))
    jac_rot = np.zeros((3, model.nv))
    err_norm = np.inf
    for _ in range(max_iters):
        data.qpos[qpos_adr] = q
        mujoco.mj_kinematics(model, data)
        err = pose_error(
            data.site_xpos[site_id], data.site_xmat[site_id].reshape(3, 3), target_pos, target_mat
        )
        err_norm = float(np.linalg.norm(err))
        if err_norm < tol:
            break
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jac_pos, jac_rot, site_id)
        q = q + dls_step(jac_pos[:, dof_adr], jac_rot[:, dof_adr], err, damping)
    return q, err_norm


def solve_ik_mjx(
    mx: mjx.Model,
    qpos: jax.Array,
    site_id: int,
    body_id: int,
    qpos_adr: Sequence[int],
    dof_adr: Sequence[int],
    target_pos: jax.Array,
    target_mat: jax.Array,
    iters: int = 20,
    damping: float = DEFAULT_DAMPING,
) -> jax.Array:
    """MJX version of `solve_ik` with a fixed iteration count (jit/vmap over qpos and targets).

    qpos: [nq] full configuration (the listed joints are the initial guess); returns qpos [nq]
    with the listed joints solved. `body_id` is the site's body.
    """
    qpos_adr, dof_adr = jnp.asarray(qpos_adr), jnp.asarray(dof_adr)
    data = mjx.make_data(mx)

    def body(_, qpos):
        d = mjx.com_pos(mx, mjx.kinematics(mx, data.replace(qpos=qpos)))
        pos, mat = d.site_xpos[site_id], d.site_xmat[site_id]
        err = pose_error(pos, mat, target_pos, target_mat, xp=jnp)
        jac_pos, jac_rot = mjx.jac(mx, d, pos, body_id)  # [nv, 3] each
        dq = dls_step(jac_pos.T[:, dof_adr], jac_rot.T[:, dof_adr], err, damping, xp=jnp)
        return qpos.at[qpos_adr].add(dq)

    return jax.lax.fori_loop(0, iters, body, qpos)


def horizontal_rotation(yaw: float | np.ndarray, xp: Any = np):
    """Tool rotation [3, 3] (columns = tool axes in world) of a horizontal hand: tool z (the
    approach direction) = (cos yaw, sin yaw, 0), tool y (the hand's up) = world z, x = y x z."""
    c, s = xp.cos(yaw), xp.sin(yaw)
    zero = xp.zeros_like(c)
    one = zero + 1.0
    return xp.stack(
        [xp.stack([-s, c, zero]), xp.stack([zero, zero, one]), xp.stack([c, s, zero])], axis=-1
    )
