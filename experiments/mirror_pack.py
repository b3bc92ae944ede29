"""Carry unfinished mirror shards from one short GPU call to the next: pack the resumable state
of every model shard of a part that has no shard file yet (its run's config, metrics, newest
checkpoint and best step: about 37 MB for the paper model) into parts of at most 15 MiB, and
unpack them into the next call's workdir, where `mirror_shard` resumes them.

python -m experiments.mirror_pack --config=... --workdir=W --shard=i/n --pack_dir=DIR   # pack
python -m experiments.mirror_pack --config=... --workdir=W --unpack=DIR                # unpack

Both calls need the same --workdir path (a run's config records its dataset's path) and the
same collection: the same config, and on a GPU the same kind of card (the MJX collection's
bits across card kinds are not checked; the resume does not compare the data).
benchmarks/gpu_mirror_shards.sh does both (DMBN_MIRROR_RESUME); docs/results/mirror_shards.md.
"""

from __future__ import annotations

import pathlib

from absl import app, flags

from dmbn_jax.io import chunks, shards
from dmbn_jax.mirror import shards as mirror_shards
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.dmbn.multi_seed import seed_workdir
from experiments import entry, mirror_setup, shard_flags
from experiments.mirror_shard import study

NAME = "mirror_runs"  # the parts are <dir>/mirror_runs.tar.partNNN
_OUT = flags.DEFINE_string("pack_dir", "", "Pack into this folder (it must hold no parts yet).")
_UNPACK = flags.DEFINE_string("unpack", "", "Unpack the parts in this folder into --workdir.")
_PART_MIB = flags.DEFINE_integer("part_mib", 15, "Largest part, MiB.")


def unfinished_runs(config, workdir: pathlib.Path, mine: list[shards.Shard]) -> list[pathlib.Path]:
    """The run folders of the model shards among ``mine`` without a shard file that hold a
    checkpoint."""
    found, _ = shards.read_shards(workdir, mine)
    root = mirror_setup.source_root(config, workdir)
    runs = []
    for s in mine:
        if s.spec["kind"] == mirror_shards.BASELINE or s.name in found:
            continue
        path = seed_workdir(root / s.spec["kind"], int(s.spec["seed"]))
        if ckpt_lib.saved_step(path) is not None:
            runs.append(path)
    return runs


def pack(config, workdir: pathlib.Path, out: pathlib.Path) -> None:
    index, count = shard_flags.part()
    runs = unfinished_runs(config, workdir, shards.part(study(config), index, count))
    if not runs:
        print("mirror_pack: no unfinished model shard with a checkpoint: nothing packed")
        return
    files = [f for r in runs for f in ckpt_lib.resume_files(r)]
    paths = chunks.pack(files, workdir, out, NAME, _PART_MIB.value << 20)
    size = sum(p.stat().st_size for p in paths) / 2**20
    steps = ", ".join(f"{r.relative_to(workdir)} at step {ckpt_lib.saved_step(r)}" for r in runs)
    print(f"mirror_pack: {steps}: {size:.1f} MiB in {len(paths)} parts in {out}")


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    if bool(_OUT.value) == bool(_UNPACK.value):
        raise ValueError("give exactly one of --pack_dir and --unpack")
    if _PART_MIB.value < 1:
        raise ValueError(f"--part_mib must be >= 1, got {_PART_MIB.value}")
    config, workdir, _ = mirror_setup.common("mirror_pack", reads_data=False)
    if _OUT.value:
        pack(config, workdir, pathlib.Path(_OUT.value))
        return
    names = chunks.unpack(pathlib.Path(_UNPACK.value), NAME, workdir)
    print(f"mirror_pack: {len(names)} files unpacked into {workdir}")


if __name__ == "__main__":
    entry.run(main)
