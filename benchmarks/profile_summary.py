"""Device time by op name from a jax.profiler perfetto trace (``perfetto_trace.json.gz``).

python -m benchmarks.profile_summary --trace=DIR_OR_FILE [--top=25]
Prints the device's kernels (events of processes whose name mentions a GPU/TPU device), summed
by name, as a Markdown table: total ms, share of device time, calls.
"""

from __future__ import annotations

import collections
import gzip
import json
import pathlib

from absl import flags

from experiments import entry

_TRACE = flags.DEFINE_string("trace", None, "perfetto_trace.json.gz, or a folder holding one")
PROCESS_NAMES: list[str] = []
_TOP = flags.DEFINE_integer("top", 25, "rows to print")


def find_trace(path: pathlib.Path) -> pathlib.Path:
    if path.is_file():
        return path
    found = sorted(path.rglob("perfetto_trace.json.gz"))
    if not found:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {path}")
    return found[-1]


def device_op_times(trace: dict) -> dict[str, tuple[float, int]]:
    """name -> (total microseconds, calls) over complete events of device processes."""
    names = {}
    for ev in trace.get("traceEvents", []):
        if ev.get("ph") == "M" and ev.get("name") == "process_name":
            names[ev.get("pid")] = str(ev.get("args", {}).get("name", ""))
    PROCESS_NAMES.extend(names.values())
    device_pids = {p for p, n in names.items() if "/device:" in n and "CPU" not in n.upper()}
    totals: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0])
    for ev in trace.get("traceEvents", []):
        if ev.get("ph") == "X" and ev.get("pid") in device_pids:
            row = totals[str(ev.get("name"))]
            row[0] += float(ev.get("dur", 0.0))
            row[1] += 1
    return {k: (v[0], int(v[1])) for k, v in totals.items()}


def main(argv) -> None:
    del argv
    path = find_trace(pathlib.Path(_TRACE.value))
    with gzip.open(path, "rt") as f:
        times = device_op_times(json.load(f))
    total = sum(t for t, _ in times.values()) or 1.0
    print(f"processes: {sorted(set(PROCESS_NAMES))}")
    print(f"trace {path.name}: device time {total / 1e3:.2f} ms in {len(times)} op names")
    print("| op | ms | share | calls |\n|---|---|---|---|")
    for name, (us, calls) in sorted(times.items(), key=lambda kv: -kv[1][0])[: _TOP.value]:
        print(f"| {name[:90]} | {us / 1e3:.3f} | {100 * us / total:.1f} % | {calls} |")


if __name__ == "__main__":
    flags.mark_flag_as_required("trace")
    entry.run(main)
