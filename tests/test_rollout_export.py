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


def _run(tmp_path, cache: str, name: str, mode: str = "") -> np.ndarray:
    out = tmp_path / f"{name}.npy"
    env = {**os.environ, "PYTHONPATH": REPO}
    run = subprocess.run(
        [sys.executable, "-c", SCRIPT, cache, str(out), mode],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert run.stdout.split()[-1] == "ok", run.stderr[-3000:]
    return np.load(out)


def test_exported_rollout_is_written_reused_and_exact(tmp_path):
    cache = str(tmp_path / "cache")
    cold = _run(tmp_path, cache, "cold")
    files = os.listdir(os.path.join(cache, "dmbn_jax_mjx_rollout"))
    assert len(files) == 1 and files[0].endswith(".jax_exported")
    warm = _run(tmp_path, cache, "warm", "forbid")
    plain = _run(tmp_path, "", "plain")  # cache off: the jitted function, traced as usual
    assert cold.shape == (2, 3, plain.shape[-1])
    assert np.all(np.isfinite(plain)) and np.abs(plain[:, -1] - plain[:, 0]).max() > 0
    np.testing.assert_array_equal(warm, cold)
    np.testing.assert_array_equal(cold, plain)
