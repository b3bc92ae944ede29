"""One GPU call that measures everything: ONE Markdown report, each part under its own limit.

From the repository root of a source tree (nothing installed but jax for the GPU):

    python3 benchmarks/gpu_report.py --out_dir=OUT [--wheels=.whl] [--budget_s=520]

writes OUT/gpu_report.md (refused if it exists, unless --overwrite) with, in this order:

1. the machine (nvidia-smi, jax/flax versions, devices, commit);
2. the train-step table of the paper model at 128x128 in the paper config's convolution path
   (s2d decoder tail and encoder stem): bf16 at B=128 K=32 (throughput), B=128 K=1 (the
   packed encoder's setting), B=1 K=1 (the authors'); f32 at B=128 K=32 (--bf16_settings,
   --f32_settings)
   (benchmarks/train_speed.py: step ms, target samples/s, GFLOP/target, MB accessed
   per target, TFLOP/s, % of bf16 peak, kernels, 16-bit ops);
3. the query table (100 steps, 1 and 16 conditioning sets, bf16 and f32; float32 means and
   stds to the host beside uint8 image means only, with the MB each moves);
4. a profile of the first bf16 setting's step: device time by kernel, each kernel with the
   HLO instruction of its name (shape and source op, from an XLA dump of part 2);
5. seeds sharing the GPU: 1, 2 and 4 processes of the paper model's train step at once
   (benchmarks/seed_sharing.py: steps/s per process and in all, the wall time of 10 seeds
   relative to one), and 1 and 2 seeds in one vmapped program per conv op (xla, gemm);
5b. the 100-episode collection, cold and warm (benchmarks/collect_speed.py), if MuJoCo
   imports;
6. a short paper-config training run (experiments/configs/dmbn.py, fixed steps) with its
   validation errors;
7. if time remains, the quality check of throughput settings on the small model
   (benchmarks/batch_quality.py, a short budget).

Every part is a fresh process under a time limit (XLA's convolution autotuning makes the
first compile of the paper step take more than 60 s on a GPU); a part that runs out keeps
what it printed, and the report is rewritten after every part, so a call cut short still
leaves every number measured so far. The parts share a JAX compilation cache.

--wheels: a folder of wheels (mujoco, mujoco-mjx, ml-collections, tensorboardX, ...)
installed with ``pip --no-index --target`` into a temporary folder put on PYTHONPATH first.
This driver uses the standard library only (argparse, not absl), so it runs before those
are there.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import re
import shlex
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
REPORT = "gpu_report.md"
BT = [sys.executable, "-m", "benchmarks.train_speed", "--devices=1"]
S2D = ["--upsample_convs=s2d", "--encoder_stems=s2d"]
PARTS = ("train", "query", "profile", "seeds", "collect", "run", "quality")
_ABSL_INFO = re.compile(r"^I\d{4} ")


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out_dir", required=True, help="folder of the report")
    parser.add_argument("--wheels", default=".whl", help="folder of wheels to install first")
    parser.add_argument("--budget_s", type=float, default=520.0, help="all parts together")
    parser.add_argument("--train_steps", type=int, default=20, help="steps per timed run")
    parser.add_argument("--run_steps", type=int, default=400, help="steps of the training run")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing report")
    parser.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated, of {PARTS}")
    parser.add_argument("--model", default="paper", help="train_speed --model (tiny: smoke)")
    parser.add_argument("--bf16_settings", default="128x32,128x1,1x1", help="BxK, bf16 train")
    parser.add_argument("--f32_settings", default="128x32", help="BxK, f32 train")
    parser.add_argument("--image_size", type=int, default=128, help="train_speed image size")
    return parser.parse_args(argv)


class Report:
    """The Markdown report, rewritten whole (atomically) after every part."""

    def __init__(self, path: pathlib.Path, deadline: float, min_part_s: float = 15.0):
        self.path, self.deadline, self.sections = path, deadline, []
        self.min_part_s = min_part_s  # a part with less time than this left is skipped

    def add(self, text: str) -> None:
        self.sections.append(text.rstrip() + "\n")
        tmp = self.path.with_suffix(".md.tmp")
        tmp.write_text("\n".join(self.sections))
        tmp.replace(self.path)
        print(text, flush=True)

    def left(self) -> float:
        return self.deadline - time.monotonic()

    def part(self, title: str, cmd: list[str], limit: float, env: dict, keep=None):
        """Run ``cmd`` for at most ``limit`` s (less if the budget is short); add its output
        (``keep``: what of it to report) and return (stdout, seconds, finished)."""
        limit = min(limit, self.left())
        if limit < self.min_part_s:
            self.add(f"## {title}\n\nskipped: {self.left():.0f} s of the budget left")
            return "", 0.0, False
        start = time.monotonic()
        try:
            done = subprocess.run(
                cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=limit
            )
            out, err, status = done.stdout, done.stderr, f"exit {done.returncode}"
        except subprocess.TimeoutExpired as e:
            out = e.stdout.decode() if isinstance(e.stdout, bytes) else e.stdout or ""
            err = e.stderr.decode() if isinstance(e.stderr, bytes) else e.stderr or ""
            status = f"stopped at its {limit:.0f} s limit"
        seconds = time.monotonic() - start
        shown = keep(out) if keep else out
        text = f"## {title}\n\n`{shlex.join(cmd[1:])}`\n\n{shown.strip()}\n\n"
        text += f"({status}, {seconds:.0f} s)"
        if status != "exit 0":
            lines = [ln for ln in err.strip().splitlines() if not _ABSL_INFO.match(ln)]
            tail = "\n".join(lines[-25:])
            text += f"\n\nstderr (last lines):\n\n```\n{tail}\n```"
        self.add(text)
        return out, seconds, status == "exit 0"


def table_lines(out: str) -> str:
    """The final Markdown tables, or (a part cut short) the settings that finished."""
    lines = out.splitlines()
    head = [ln for ln in lines if ln.startswith(("device:", "parameters:"))]
    tables = [ln for ln in lines if ln.startswith("|")]
    done = [ln.strip() for ln in lines if ln.startswith("  ")]
    return "\n".join(head + (tables or done))


def install_wheels(folder: pathlib.Path, env: dict) -> str:
    """pip-install the wheels of ``folder`` into a temporary target on PYTHONPATH."""
    wheels = sorted(folder.glob("*.whl")) if folder.is_dir() else []
    if not wheels:
        return f"no wheels in {folder}"
    target = tempfile.mkdtemp(prefix="dmbn_site_")
    cmd = [sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps"]
    cmd += ["--no-compile", "--target", target, *map(str, wheels)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode:
        return f"pip failed ({done.returncode}): {done.stderr.strip()[-500:]}"
    env["PYTHONPATH"] = os.pathsep.join([target, env["PYTHONPATH"]])
    return f"installed {len(wheels)} wheels from {folder} into {target}"


def machine(env: dict, note: str) -> str:
    def run(cmd: list[str]) -> str:
        try:
            done = subprocess.run(
                cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=60
            )
            return (done.stdout or done.stderr).strip()
        except (OSError, subprocess.TimeoutExpired) as e:
            return f"{cmd[0]}: {e}"

    smi = run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv"])
    code = (
        "import jax, flax; print('jax', jax.__version__, 'flax', flax.__version__, jax.devices())"
    )
    commit = run(["git", "log", "-1", "--format=%h %s"])
    return (
        f"# GPU report ({datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC)\n\n"
        f"```\n{smi}\n{run([sys.executable, '-c', code])}\ncommit: {commit}\n{note}\n```"
    )


def hlo_of_kernels(summary: str, dump: pathlib.Path) -> str:
    """The profile's kernel table with, per kernel, the HLO instruction of that name in the
    dumped optimized train step compiled first (the profiled setting: its shape and the op
    it came from)."""
    steps = sorted(dump.glob("*jit_step*after_optimizations.txt"))  # module_<n> order
    if not steps:
        return summary + f"\n\n(no optimized jit_step HLO in {dump})"
    hlo = steps[0].read_text()
    lines = []
    for line in summary.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if not line.startswith("|") or len(cells) < 4 or cells[0] in ("op", "---"):
            lines.append(line)
            continue
        name = cells[0]
        candidates = {name, re.sub(r"_(\d+)$", r".\1", name)}
        found = ""
        for cand in candidates:
            m = re.search(rf"^\s+(?:ROOT )?%{re.escape(cand)} = (.*)$", hlo, re.MULTILINE)
            if m:
                shape = m.group(1).split(" fusion(")[0].split(" custom-call(")[0][:80]
                op = re.search(r'op_name="([^"]*)"', m.group(1))
                found = f"{shape} {op.group(1)[-70:] if op else ''}"
                break
        lines.append(f"{line} {found or '-'} |")
    return "\n".join(lines).replace(
        "| op | ms | share | calls |", "| op | ms | share | calls | HLO |"
    )


def last_val(workdir: pathlib.Path) -> str:
    """The last validation record of a training workdir's metrics.jsonl, as a table."""
    path = workdir / "metrics.jsonl"
    if not path.exists():
        return f"(no {path})"
    vals = [json.loads(ln) for ln in path.read_text().splitlines() if '"split": "val"' in ln]
    train = [json.loads(ln) for ln in path.read_text().splitlines() if '"split": "train"' in ln]
    if not vals:
        return "(no validation record)"
    rows = [f"| {k} | {v:.5g} |" for k, v in sorted(vals[-1].items()) if isinstance(v, float)]
    rate = f"{train[-1].get('steps_per_s', float('nan')):.1f}" if train else "-"
    return (
        f"validation at step {vals[-1]['step']} (last logged train rate {rate} steps/s):\n\n"
        "| metric | value |\n|---|---|\n" + "\n".join(rows)
    )


def collection(report: Report, env: dict, scratch: pathlib.Path) -> str:
    """Time ``experiments.collect`` of 100 episodes (MJX, serial rendering) twice, with an
    empty and then the filled JAX compilation cache; returns the dataset folder ('' if
    MuJoCo does not import here)."""
    probe = subprocess.run(
        [sys.executable, "-c", "import mujoco, mujoco.mjx"], env=env, capture_output=True
    )
    if probe.returncode:
        report.add("## Collection\n\nskipped: mujoco / mujoco.mjx do not import here")
        return ""
    rows = ["| run | command s | physics s (planning, compile) | render s | write s |",
            "|---|---|---|---|---|"]  # fmt: skip
    dataset = ""
    for kind in ("cold", "warm"):
        workdir = scratch / f"collect_{kind}"
        cmd = [sys.executable, "-m", "experiments.collect", "--progress=false",
               f"--workdir={workdir}", f"--compilation_cache_dir={scratch / 'collect_cache'}",
               "--config.num_episodes=100", "--config.physics=mjx",
               "--config.render_workers=0", "--config.batch_size=100",
               "--config.contact_sheet=False"]  # fmt: skip
        _, seconds, ok = report.part(f"Collection, 100 episodes, {kind} cache", cmd, 100, env)
        summary = workdir / "summary.json"
        if not (ok and summary.exists()):
            break
        t = json.loads(summary.read_text())["timings"]
        rows.append(
            f"| {kind} | {seconds:.1f} | {t['physics_s']:.1f} | {t['render_s']:.1f} "
            f"| {t['write_s']:.1f} |"
        )
        dataset = str(workdir / "dataset")
    report.add("## Collection summary (MJX B=100, rendering in the process)\n\n" + "\n".join(rows))
    return dataset


def train_run(report: Report, env: dict, scratch: pathlib.Path, data: str, steps: int) -> None:
    """A short run of the paper config (experiments/configs/dmbn.py) on the published data if
    found (``$DMBN_REFERENCE_DATA`` or ../shared/reference_data/data2020), else on the
    collected dataset; its validation errors."""
    reference = [pathlib.Path(p) for p in (env.get("DMBN_REFERENCE_DATA", ""),) if p]
    reference.append(REPO.parent / "shared" / "reference_data" / "data2020")
    found = next((p for p in reference if p.is_dir()), None)
    if found is not None:
        source = ["--config.data.source=reference", f"--config.data.reference_src={found}"]
    elif data:
        source = [f"--config.data.source={data}"]
    else:
        report.add("## Paper-config training run\n\nskipped: no published data, no MuJoCo")
        return
    run_dir = scratch / "train_run"
    cfg = "--config.train."
    cmd = [sys.executable, "-m", "experiments.train", "--config=experiments/configs/dmbn.py",
           f"--workdir={run_dir}", *source, f"{cfg}steps={steps}", f"{cfg}eval_every={steps}",
           f"{cfg}checkpoint_every={steps}", f"{cfg}log_every={max(steps // 4, 1)}",
           f"{cfg}progress=False", "--config.figure.enabled=False",
           "--config.eval.at_start=False"]  # fmt: skip
    report.part(
        f"Paper-config training run ({steps} steps, {'published' if found else 'collected'} data)",
        cmd,
        120,
        env,
        lambda out: last_val(run_dir) + "\n\n" + "\n".join(out.strip().splitlines()[-5:]),
    )


def main(argv: list[str]) -> None:
    args = parse_args(argv)
    parts = [p for p in args.parts.split(",") if p]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        raise ValueError(f"--parts: unknown {unknown}; choose from {PARTS}")
    out_dir = pathlib.Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / REPORT
    if path.exists() and not args.overwrite:
        raise FileExistsError(f"{path} exists; pass --overwrite to replace it")
    report = Report(path, time.monotonic() + args.budget_s)
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p)
    wheels = pathlib.Path(args.wheels)
    note = install_wheels(wheels if wheels.is_absolute() else REPO / wheels, env)
    scratch = pathlib.Path(tempfile.mkdtemp(prefix="dmbn_gpu_report_"))
    env["JAX_COMPILATION_CACHE_DIR"] = str(scratch / "jax_cache")
    report.add(machine(env, note))
    bt = [*BT, f"--model={args.model}", f"--image_size={args.image_size}", *S2D]
    steps = f"--steps={args.train_steps}"
    dump, prof = scratch / "xla_dump", scratch / "profile"
    if "train" in parts:
        dump_env = {**env, "XLA_FLAGS": f"{env.get('XLA_FLAGS', '')} --xla_dump_to={dump}".strip()}
        report.part(
            "Train step, bf16, s2d/s2d (the paper config's path)",
            [*bt, "--dtypes=bfloat16", f"--settings={args.bf16_settings}", steps, "--num_sets="],
            200,
            dump_env,
            table_lines,
        )
        report.part(
            "Train step, f32, s2d/s2d",
            [*bt, "--dtypes=float32", f"--settings={args.f32_settings}", steps, "--num_sets="],
            75,
            env,
            table_lines,
        )
    if "query" in parts:
        report.part(
            "Query (100 steps)",
            [*bt, "--dtypes=bfloat16,float32", "--settings=", "--num_sets=1,16"],
            60,
            env,
            table_lines,
        )
    if "profile" in parts:
        report.part(
            "Profile, bf16 s2d/s2d B=128 K=32 (3 steps traced)",
            [
                *bt,
                "--dtypes=bfloat16",
                f"--settings={args.bf16_settings.split(',')[0]}",
                "--steps=3",
                "--num_sets=",
                f"--profile_dir={prof}",
            ],  # fmt: skip
            60,
            env,
            table_lines,
        )
        report.part(
            "Device time by kernel (HLO: the instruction of that name in the dumped step)",
            [sys.executable, "-m", "benchmarks.profile_summary", f"--trace={prof}", "--top=20"],
            30,
            env,
            lambda out: hlo_of_kernels(out, dump),
        )
    if "seeds" in parts:
        # fmt: off
        report.part(
            "Seeds sharing the GPU (paper model, bf16, B=32 K=4: the mirror study's setting)",
            [sys.executable, "-m", "benchmarks.seed_sharing", f"--model={args.model}",
             f"--image_size={args.image_size}", "--procs=1,2,4", "--setting=32x4",
             "--steps=200", "--program_seeds="],
            150,
            env,
            lambda out: "\n".join(ln for ln in out.splitlines() if ln.startswith(("|", "set"))),
        )
        report.part(
            "Seeds in one program (one vmapped step; conv op xla: grouped, gemm: batched matmuls)",
            [sys.executable, "-m", "benchmarks.seed_sharing", f"--model={args.model}",
             f"--image_size={args.image_size}", "--procs=1", "--setting=32x4", "--steps=50",
             "--program_seeds=1,2", "--conv_ops=xla,gemm"],
            240,
            env,
            lambda out: "\n".join(ln for ln in out.splitlines() if ln.startswith(("|", "seeds"))),
        )
        # fmt: on
    data = collection(report, env, scratch) if "collect" in parts else ""
    if "run" in parts:
        train_run(report, env, scratch, data, args.run_steps)
    if "quality" in parts:
        report.part(
            "Quality of throughput settings (small model, short budget)",
            [
                sys.executable,
                "-m",
                "benchmarks.batch_quality",
                f"--workdir={scratch / 'quality'}",
                "--target_samples=16384",
                "--settings=1x1,32x4,128x32",
                "--learning_rates=1e-3,3e-3",
                "--seeds=0,1",
            ],  # fmt: skip
            report.left(),
            env,
        )
    report.add(f"(report {path}; scratch files in {scratch})")


if __name__ == "__main__":
    try:
        main(sys.argv[1:])
    except (ValueError, OSError) as err:  # the commands' contract: one line, status 2
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
