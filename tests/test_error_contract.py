# ruff: noqa: E501 (one command a line in the table)
"""Every command keeps the error contract: a bad argument prints one ``error: ...`` line (the
notebook's command: argparse's ``<prog>: error: ...`` after its usage line) and
exits with status 2 (experiments/entry.py), before any work starts.

One process imports the heavy libraries once and forks a child per command, which runs it as
``python -m <module> <bad arguments>`` would (runpy); the bad inputs are cheap (a path that does
not exist, a flag value that cannot parse, a config of the wrong kind).
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
MISSING = "/nonexistent/dmbn"  # no such path on any machine we run on
TINY = "--config=experiments/configs/experiments.py:tiny"

# module -> (bad arguments, a word the error line names); "{tmp}" is a fresh empty folder. A
# second case of a command is keyed "<module>:<what>" (e.g. a flag every sweep shares).
BAD_INPUTS = {
    "experiments.train": ([f"--config=experiments/configs/tiny.py:{MISSING}", "--workdir={tmp}/w"], "does not exist"),
    "experiments.seed_study": (["--config=experiments/configs/tiny.py:x", "--workdir={tmp}/w", "--seeds=a"], "seeds"),
    "experiments.collect": (["--workdir={tmp}/w", "--config.num_episodes=many"], "num_episodes"),
    "experiments.import_reference": ([f"--src={MISSING}", "--out={tmp}/w"], MISSING),
    "experiments.quickstart_figure": ([f"--workdir={MISSING}"], MISSING),
    "experiments.convert_checkpoint": ([f"--workdir={MISSING}", "--flat_optimizer=true"], MISSING),
    "experiments.exp_long_term": ([TINY, "--workdir={tmp}/w", f"--dmbn_workdir={MISSING}"], MISSING),
    "experiments.exp_missing_modality": ([TINY, "--workdir={tmp}/w", f"--data={MISSING}"], MISSING),
    "experiments.exp_horizon": ([TINY, "--workdir={tmp}/w", f"--dmbn_workdir={MISSING}"], MISSING),
    "experiments.exp_latent": ([TINY, "--workdir={tmp}/w", f"--data={MISSING}"], MISSING),
    "experiments.exp_tsne_all": ([TINY, "--workdir={tmp}/w", f"--dmbn_workdir={MISSING}"], MISSING),
    "experiments.exp_ablation": ([TINY, "--workdir={tmp}/w", f"--data={MISSING}"], MISSING),
    "experiments.exp_missing_modality:shard": ([TINY, "--workdir={tmp}/w", "--shard=2/2"], "--shard"),
    "experiments.exp_horizon:shard": ([TINY, "--workdir={tmp}/w", "--shard=1"], "--shard"),
    "experiments.exp_long_term:shard": ([TINY, "--workdir={tmp}/w", "--shard=0/0"], "--shard"),
    "experiments.exp_ablation:shard": ([TINY, "--workdir={tmp}/w", "--shard=a/b"], "--shard"),
    "experiments.exp_horizon:merge": ([TINY, "--workdir={tmp}/w", "--merge", "--list"], "--merge"),
    "experiments.exp_mirror": ([TINY, "--workdir={tmp}/w"], "mirror.py"),
    "experiments.exp_template_matching": ([TINY, "--workdir={tmp}/w"], "mirror.py"),
    "experiments.exp_generalization": ([TINY, "--workdir={tmp}/w"], "mirror.py"),
    "experiments.mirror_gate_curve": ([TINY, "--workdir={tmp}/w"], "mirror.py"),
    "experiments.mirror_merge": ([TINY, "--workdir={tmp}/w"], "mirror.py"),
    "experiments.mirror_hand_rule": (
        ["--config=experiments/configs/mirror.py:tiny", "--workdir={tmp}/w", "--choose_on=test"],
        "--choose_on",
    ),
    "experiments.mirror_shard": ([TINY, "--workdir={tmp}/w"], "mirror.py"),
    "experiments.mirror_pack": ([TINY, "--workdir={tmp}/w", "--pack_dir={tmp}/o"], "mirror.py"),
    "experiments.mirror_pack:unpack": (
        ["--config=experiments/configs/mirror.py:tiny", "--workdir={tmp}/w", f"--unpack={MISSING}"],
        "mirror_runs.tar.partNNN",
    ),
    "experiments.learning_curve": (
        ["--config=experiments/configs/quickstart.py", "--workdir={tmp}/w", "--points=0"],
        "--points",
    ),
    "experiments.mirror_train": ([TINY, "--workdir={tmp}/w"], "mirror.py"),
    "experiments.calibrate_camera": ([f"--src={MISSING}", "--out={tmp}/c.json"], MISSING),
    "experiments.replay_reference": ([f"--src={MISSING}", "--workdir={tmp}/w"], MISSING),
    "experiments.arm_shape": ([f"--src={MISSING}"], MISSING),
    "experiments.domain_gap": (["--config=experiments/configs/tiny.py:x", "--workdir={tmp}/w", "--twin_episodes=4"], "--twin_episodes"),
    "experiments.explore": (["--workdir={tmp}/w", "--episodes=a,b"], "--workdir"),
    "benchmarks.batch_quality": (["--workdir={tmp}/w", "--settings=big"], "BxK"),
    "benchmarks.collect_speed": (["--image_size=large"], "image_size"),
    "benchmarks.memory": (["--batch_sizes=some"], "batch_sizes"),
    "benchmarks.query_speed": (["--size=huge"], "size"),
    "benchmarks.train_speed": (["--batch_sizes=some"], "batch_sizes"),
    "benchmarks.seed_sharing": (["--procs=some"], "--procs"),
    "benchmarks.gpu_report": (["--out_dir={tmp}/g", "--parts=fly"], "--parts"),
    "benchmarks.profile_summary": ([f"--trace={MISSING}"], MISSING),
}  # fmt: skip

FORK_PROGRAM = r"""
import json, os, runpy, sys, traceback
import absl.app, flax, jax, matplotlib, ml_collections, numpy, optax, orbax.checkpoint  # noqa
out = {}
for case, args in json.loads(sys.argv[1]).items():
    module = case.split(":")[0]
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        os.dup2(w, 1)
        os.dup2(w, 2)
        sys.argv = [module.replace(".", "/") + ".py", *args]
        code = 0
        try:
            runpy.run_module(module, run_name="__main__", alter_sys=True)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
        except BaseException:
            traceback.print_exc()
            code = 99
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    os.close(w)
    with os.fdopen(r) as f:
        text = f.read()
    out[case] = [os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]), text]
print(json.dumps(out))
"""


def _every_command() -> list[str]:
    """Every module of experiments/ and benchmarks/ that runs as a command."""
    found = []
    for folder in ("experiments", "benchmarks"):
        for path in sorted((REPO / folder).glob("*.py")):
            if re.search(r'^if __name__ == "__main__":', path.read_text(), re.M):
                found.append(f"{folder}.{path.stem}")
    return [*found, "experiments.explore"]  # the notebook, a command through entry.run too


def test_the_table_names_every_command():
    assert sorted(k for k in BAD_INPUTS if ":" not in k) == sorted(_every_command())
    assert {k.split(":")[0] for k in BAD_INPUTS} == set(_every_command())


@pytest.fixture(scope="module")
def failures(tmp_path_factory):
    """module -> (exit status, output) of every command given its bad arguments; two forking
    processes share the table."""
    tmp = tmp_path_factory.mktemp("bad")
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl"}
    env.pop("DMBN_DEBUG", None)
    table = {m: [a.format(tmp=tmp) for a in args] for m, (args, _) in BAD_INPUTS.items()}
    names = sorted(table)
    halves = [names[0::2], names[1::2]]
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", FORK_PROGRAM, json.dumps({m: table[m] for m in half})],
            cwd=tmp,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for half in halves
    ]
    out = {}
    for proc in procs:
        stdout, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, stderr[-3000:]
        out.update(json.loads(stdout.strip().splitlines()[-1]))
    return out


@pytest.mark.parametrize("module", sorted(BAD_INPUTS))
def test_a_bad_argument_is_one_error_line_and_status_2(failures, module):
    code, text = failures[module]
    errors = [line for line in text.splitlines() if "error: " in line]
    assert code == 2 and len(errors) == 1 and "Traceback" not in text, text[-3000:]
    assert BAD_INPUTS[module][1] in errors[0], errors[0]
