"""The exported (jax.export) MJX rollout that later processes reuse instead of re-tracing MJX.

Runs in subprocesses: the persistent compilation cache is global JAX config.
"""

import os
import subprocess
import sys

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = """
import dataclasses, sys
import numpy as np
from dmbn_jax import compilation_cache
from envs import collect, rollout
from envs.scene import SceneConfig, build_scene

cache, out, forbid = sys.argv[1], sys.argv[2], sys.argv[3] == "forbid"
compilation_cache.enable(cache)
if forbid:  # a warm run must deserialize, not trace and export again
    def no_export(*args, **kwargs):
        raise AssertionError("exported again")
    rollout.export.export = no_export
model, info = build_scene(SceneConfig(image_size=64))
plan = collect.episode_plan(0, 2, ("push", "grasp"))
specs = rollout.plan_episodes(model, info, plan.actions, plan.thetas)
specs = [dataclasses.replace(s, ctrl=s.ctrl[: 2 * info.substeps], n_frames=3) for s in specs]
traj = rollout.rollout_mjx(model, info, specs, chunk=2)  # the batched (vmapped) path
np.save(out, traj["qpos"])
print("failed" if rollout._EXPORT_FAILED else "ok")
"""


def _start(tmp_path, cache: str, name: str, mode: str = "") -> subprocess.Popen:
    """Starts the script; its output goes to files (a full pipe would block it while another
    run is waited for)."""
    env = {**os.environ, "PYTHONPATH": REPO}
    args = [sys.executable, "-c", SCRIPT, cache, str(tmp_path / f"{name}.npy"), mode]
    with open(tmp_path / f"{name}.out", "w") as out, open(tmp_path / f"{name}.err", "w") as err:
        return subprocess.Popen(args, env=env, stdout=out, stderr=err, text=True)


def _finish(tmp_path, proc: subprocess.Popen, name: str) -> np.ndarray:
    try:
        proc.wait(timeout=600)
    finally:
        proc.kill()  # a no-op unless it timed out
    stderr = (tmp_path / f"{name}.err").read_text()[-3000:]
    assert proc.returncode == 0, stderr
    assert (tmp_path / f"{name}.out").read_text().split()[-1] == "ok", stderr
    return np.load(tmp_path / f"{name}.npy")


def test_exported_rollout_is_written_reused_and_exact(tmp_path):
    cache = str(tmp_path / "cache")
    # The plain run (cache off: the jitted function, traced as usual) shares nothing with the
    # cold one (trace, export, compile): on two cores they compile at the same time.
    plain_run = _start(tmp_path, "", "plain")
    try:
        cold = _finish(tmp_path, _start(tmp_path, cache, "cold"), "cold")
        files = os.listdir(os.path.join(cache, "dmbn_jax_mjx_rollout"))
        assert len(files) == 1 and files[0].endswith(".jax_exported")
        warm = _finish(tmp_path, _start(tmp_path, cache, "warm", "forbid"), "warm")
        plain = _finish(tmp_path, plain_run, "plain")
    finally:
        plain_run.kill()  # a failed cold or warm run leaves no process behind
    assert cold.shape == (2, 3, plain.shape[-1])
    assert np.all(np.isfinite(plain)) and np.abs(plain[:, -1] - plain[:, 0]).max() > 0
    np.testing.assert_array_equal(warm, cold)
    np.testing.assert_array_equal(cold, plain)
