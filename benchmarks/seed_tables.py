"""The tables of benchmarks/seed_sharing.py from train_speed's train rows (no flags, so that
they import anywhere): P processes at once, and S seeds in one vmapped program per conv op."""

from __future__ import annotations

import math

HEADER = (
    "| processes | step ms (each, median) | steps/s per process | steps/s in all | speed-up "
    "| wall of {n} seeds / one seed | GFLOP per target |\n" + "| --- " * 7 + "|"
)
PROGRAM_HEADER = (
    "| conv op | seeds in one program | step ms | seed-steps/s | speed-up | wall of {n} seeds "
    "/ one seed | GFLOP per target |\n" + "| --- " * 7 + "|"
)


def train_rows(out: str) -> list[list[str]]:
    """The cells of every train row train_speed printed ('  train | k | dtype | ...')."""
    rows = [ln for ln in out.splitlines() if ln.startswith("  train |")]
    return [[c.strip() for c in r.split("|")[1:-1]] for r in rows]


def table(results: dict[int, list[list[str]]], seeds: int) -> str:
    """The Markdown table (train_row's columns: 5 = step ms, 8 = GFLOP per target)."""
    lines = [HEADER.format(n=seeds)]
    single = None
    for procs, cells in results.items():
        ms = sorted(float(c[5]) for c in cells)
        per = [1e3 / m for m in ms]
        total = sum(per)
        single = single or (total if procs == 1 else None)
        speedup = total / single if single else math.nan
        # seeds run P at a time: ceil(n / P) rounds of one seed at the per-process rate
        wall = math.ceil(seeds / procs) * (single / (total / procs)) if single else math.nan
        lines.append(
            f"| {procs} | {', '.join(f'{m:.2f}' for m in ms)} | {total / procs:.1f} "
            f"| {total:.1f} | {speedup:.2f} | {wall:.2f} | {cells[0][8]} |"
        )
    return "\n".join(lines)


def program_label(label: str) -> tuple[str, int]:
    """train_speed's conv label ('s2d/s2d/gemm x4 seeds') -> (conv op, seeds)."""
    conv, _, seeds = label.partition(" x")
    parts = conv.split("/")
    op = parts[2] if len(parts) > 2 else "xla"
    return op, int(seeds.split()[0]) if seeds else 1


def program_table(cells: list[list[str]], seeds: int, single_ms: float) -> str:
    """The seeds-in-one-program table (cells: train_speed rows, 2 = label, 5 = step ms, 8 =
    GFLOP/target; single_ms: one 'xla' seed alone, the one-process run of the first table)."""
    runs = {program_label(c[2]): (float(c[5]), c[8]) for c in cells}
    lines = [PROGRAM_HEADER.format(n=seeds)]
    for (op, s), (ms, gflop) in sorted(runs.items()):
        rate = 1e3 * s / ms
        wall = math.ceil(seeds / s) * ms / single_ms
        lines.append(f"| {op} | {s} | {ms:.2f} | {rate:.1f} | {rate * single_ms / 1e3:.2f} "
                     f"| {wall:.2f} | {gflop} |")  # fmt: skip
    return "\n".join(lines)
