"""The twin as a model sees it: the hinged hand grasps by contact alone, the replay command
reports pixel error beside the IoU, the domain-gap command runs end to end (tiny sizes)."""

import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from envs import actions, collect, robot
from envs.rollout import plan_episodes, rollout_c
from envs.scene import build_scene, scene_config

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = "experiments/configs/tiny.py:replaced"  # the command sets each run's data source
THETAS = (0.3, 2.9, 4.5)  # ahead, pointing back at the base, to the right


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": REPO, "MUJOCO_GL": "egl"}


def test_hand_closes_around_the_object_and_lifts_it_without_a_weld():
    model, info = build_scene(scene_config("default", image_size=32))
    assert set(model.eq_type.tolist()) == {int(mujoco.mjtEq.mjEQ_JOINT)}  # fingers follow
    me = info.agents["self"]
    hinges = [model.joint(f"self_{j}").id for j in robot.FINGER_JOINTS]
    assert all(model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE for j in hinges)
    specs = plan_episodes(model, info, ["grasp"] * len(THETAS), np.array(THETAS))
    traj = rollout_c(model, info, specs)
    data = mujoco.MjData(model)
    touching_opening = robot.opening_for_pad_x(info.object_radius + robot.PAD_RADIUS)
    for i, s in enumerate(specs):
        n = s.n_frames
        pos, quat = traj["object_pos"][i, :n], traj["object_quat"][i, :n]
        lift = pos[-1, 2] - pos[0, 2]
        assert lift == pytest.approx(actions.LIFT_HEIGHT, abs=0.02), (THETAS[i], lift)
        motion = collect.motion_stats(pos, quat)
        assert motion["drift"] <= collect.MAX_GRASP_DRIFT, (THETAS[i], motion)
        assert motion["max_tilt_deg"] <= collect.MAX_TILT_DEG, (THETAS[i], motion)
        # held by the pads' contacts: closed past touching, short of fully closed
        data.qpos[:] = traj["qpos"][i, n - 1]
        mujoco.mj_forward(model, data)
        pads = {
            int(g)
            for c in data.contact[: data.ncon]
            for g in (c.geom1, c.geom2)
            if info.object_geom_id in (c.geom1, c.geom2) and g in me.finger_geom_ids
        }
        assert len(pads) >= 2, (THETAS[i], pads)
        opening = data.qpos[me.joint_qpos_adr[6]]
        assert robot.HAND_CLOSED + 0.005 < opening < touching_opening, (THETAS[i], opening)
        angles = data.qpos[me.finger_qpos_adr]
        np.testing.assert_allclose(angles, robot.FINGER_GAIN * opening, atol=0.05)


def test_replay_command_reports_iou_and_pixel_error(reference_data_dir, tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "experiments.replay_reference", f"--src={reference_data_dir}",
         f"--workdir={tmp_path}", "--demos=45-46", "--every=4"],
        cwd=REPO, env=_env(), capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    out = run.stdout
    assert "hand IoU med" in out and "img MSE med" in out, out
    for metric in ("iou_median", "iou_p10", "hand_iou_median", "image_mse_median"):
        assert f"target {metric}" in out, out
    assert (tmp_path / "replay.json").exists() and (tmp_path / "replay.png").exists()


def test_domain_gap_command_runs_on_a_tiny_config(reference_data_dir, tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "experiments.domain_gap", f"--config={TINY}",
         f"--workdir={tmp_path}", "--twin_episodes=20", "--config.train.steps=4",
         "--config.train.eval_every=4", "--config.train.checkpoint_every=4",
         f"--config.data.reference_src={reference_data_dir}"],
        cwd=REPO, env=_env(), capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    rows = [line for line in run.stdout.splitlines() if line.startswith(("published ", "twin "))]
    assert len(rows) == 4, run.stdout
    for line in rows:
        own, other = (float(v) for v in line.split()[2:4])
        assert np.isfinite(own) and np.isfinite(other) and own > 0 and other > 0


def test_domain_gap_refuses_a_tiny_twin_set(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "experiments.domain_gap", f"--config={TINY}",
         f"--workdir={tmp_path}", "--twin_episodes=4"],
        cwd=REPO, env=_env(), capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 2 and "error: " in run.stderr and "--twin_episodes" in run.stderr
