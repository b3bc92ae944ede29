"""Importer for the DMBN authors' published data (data2020) into our dataset format.

Source layout (see /work/shared/reference_data/README.md)::

    <src>/<demo>/<grasp|move>/<k>.jpeg          frame k, 128x128 RGB, k = 0, 1, ...
    <src>/<demo>/<grasp|move>/joint_<demo>.txt  T x 7: 6 arm angles (rad) + hand opening
    <src>/<demo>/<grasp|move>/endpoint_<demo>.txt  T x 7: end-effector pose (+ hand opening)
    <src>/<demo>/<grasp|move>/object_<demo>.txt    T x 3: object position (m)

Frame rule. A folder holds N >= T + 1 frames for T joint rows. Episode step r (r = 0..T-1)
pairs joint/endpoint/object row r with frame k = r + frame_offset; the frames before
frame_offset and after T - 1 + frame_offset have no joint row and are dropped (counted in each
episode's info). Default frame_offset = 1, measured on the published data with
reference_alignment.py (`python -m experiments.import_reference --src=... --check_alignment`):

    offset  motion r  best in  object px  best in     (motion: 100 folders, object: 59)
        -1     0.422       25      0.181       16
         0     0.487        5      0.149        6
        +1     0.537       62      0.112       33
        +2     0.468        8      0.162        4

motion r: correlation of frame-to-frame image change with joint speed (grasps: +1 best in 43 of
50; pushes move at near-constant speed and barely discriminate). object px: residual of a linear
map from object position to the yellow object's pixel centroid (pushes: +1 best in 32 of 47).
So frame 0 shows the scene before the first recorded row, and frames 1..T are used -- exactly all
frames of the 93 folders that hold T + 1. frame_offset=0 gives the literal "first T frames" rule.

Episodes: 'image' uint8 [T, 128, 128, 3], 'joint' float32 [T, 7] (raw, no scaling), 'ee_pose'
float32 [T, 7] (endpoint file), 'object_pos' float32 [T, 3]; action 'push' for move, 'grasp' for
grasp; theta unknown (None). Order: demo 0 grasp, demo 0 move, demo 1 grasp, ...
Splits: the authors' (as inferred): train demos 0-39, val 40-44, test 45-49.

Integrity: every frame is decoded in full and checked (`check_frame`), since a JPEG damaged in
place (same size) often still decodes: Pillow's ``verify()`` and a full ``load()``, the JPEG
marker structure (byte stuffing, restart order, EOI at the end), no frame mostly one flat value
(published frames: at most 47.6 % of pixels share one value; threshold 90 %), and no 8x8 block
edges far stronger than any other column/row phase (a desynchronised entropy decode; published
frames: ratio at most 1.25 over all 6962, threshold 1.5; ``block_edge_ratio``). Measured with
the first version of that check (edges vs inside blocks, threshold 2.0) on 100 published
frames damaged in place: 16 bytes inverted at a random spot in the middle caught in 53 of 100
cases, 64 random bytes in 64, a quarter of the file zeroed in 76; single flipped bits mostly
pass (19 of 100), as they change a few coefficients. The phase-relative version catches more
(16 inverted bytes at the exact middle: 60 of 87 decodable frames against 53) and no longer
flags a clean frame whose sharp edges fall on block boundaries. Each episode's info records
the sha256 of the source files it was made from (``source_sha256``), so a re-import says what
changed.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import io
import logging
import os
import pathlib
import re
from collections.abc import Iterable, Mapping

import numpy as np
from PIL import Image

from dmbn_jax.data.reader import Dataset, load_dataset, read_metadata
from dmbn_jax.data.schema import Episode
from dmbn_jax.data.writer import DatasetWriter
from dmbn_jax.io import locks
from dmbn_jax.io.atomic import clean_leftovers
from dmbn_jax.io.checksums import sha256_file
from dmbn_jax.io.progress import bar

ACTIONS: dict[str, str] = {"grasp": "grasp", "move": "push"}  # source folder -> our label
REFERENCE_SPLITS: dict[str, range] = {
    "train": range(0, 40),
    "val": range(40, 45),
    "test": range(45, 50),
}
FRAME_OFFSET = 1
IMAGE_SIZE = (128, 128)  # (H, W)
# signal name -> (file stem, columns, dataset modality)
TABLES: dict[str, tuple[str, int]] = {
    "joint": ("joint", 7),
    "ee_pose": ("endpoint", 7),
    "object_pos": ("object", 3),
}
_FRAME_RE = re.compile(r"^(\d+)\.jpeg$")
FLAT_FRACTION = 0.9  # a frame with more pixels of one value is damaged (published: <= 0.476)
# Steps across 8x8 block edges vs the strongest other column/row phase: published frames
# <= 1.25 (all 6962), a clean block-aligned synthetic square 1.10; 16 inverted bytes
# mid-file: 60 of 87 decodable damaged published frames above 1.5 (the old edges-vs-inside ratio
# at 2.0 caught 53, and flagged that clean square at 3.31).
BLOCK_EDGE_RATIO = 1.5
_log = logging.getLogger(__name__)


class ReferenceFormatError(ValueError):
    """The source tree does not follow the published layout; the message names the file."""


@dataclasses.dataclass(frozen=True)
class FolderPlan:
    """One <demo>/<action> folder, its tables parsed, before any image is decoded.

    tables: modality name -> float32 [T, C]; table_sha256: modality name -> sha256 of its
    file. frames: paths of the T frames used, in order.
    """

    demo: int
    folder_action: str
    path: pathlib.Path
    tables: dict[str, np.ndarray]
    frames: list[pathlib.Path]
    num_frames: int
    frame_offset: int
    table_sha256: dict[str, str] = dataclasses.field(default_factory=dict)

    @property
    def length(self) -> int:
        return len(self.frames)


def discover(src: pathlib.Path) -> list[tuple[int, str, pathlib.Path]]:
    """(demo, action folder, path) of every episode folder, ordered by demo then action."""
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: source directory does not exist")
    demos = []
    for p in src.iterdir():
        if not p.is_dir():
            continue  # stray files (README, .DS_Store) are not episodes
        if not p.name.isdigit():
            raise ReferenceFormatError(f"{p}: demo folders must be named by an integer")
        demos.append((int(p.name), p))
    if not demos:
        raise ReferenceFormatError(f"{src}: no <demo> folders found")
    found = []
    for demo, p in sorted(demos):
        subdirs = {q.name for q in p.iterdir() if q.is_dir()}
        unknown = subdirs - set(ACTIONS)
        if unknown:
            raise ReferenceFormatError(f"{p}: unknown action folders {sorted(unknown)}")
        for action in sorted(ACTIONS):
            if action not in subdirs:
                raise ReferenceFormatError(f"{p / action}: action folder is missing")
            found.append((demo, action, p / action))
    return found


def read_table(path: pathlib.Path, columns: int) -> np.ndarray:
    """float32 [rows, columns] from a whitespace-separated text file."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file is missing")
    try:
        table = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise ReferenceFormatError(f"{path}: not a table of numbers ({err})") from err
    if table.shape[0] == 0:
        raise ReferenceFormatError(f"{path}: has no rows")
    if table.shape[1] != columns:
        raise ReferenceFormatError(f"{path}: has {table.shape[1]} columns, expected {columns}")
    if not np.all(np.isfinite(table)):
        raise ReferenceFormatError(f"{path}: contains NaN or inf")
    return table.astype(np.float32)


def list_frames(folder: pathlib.Path) -> int:
    """Number of frames; they must be exactly 0.jpeg .. (N-1).jpeg."""
    ks = sorted(int(m.group(1)) for p in folder.iterdir() if (m := _FRAME_RE.match(p.name)))
    missing = sorted(set(range(len(ks))) - set(ks))
    if missing:
        raise ReferenceFormatError(f"{folder / f'{missing[0]}.jpeg'}: frame is missing")
    return len(ks)


def plan_folder(demo: int, action: str, folder: pathlib.Path, frame_offset: int) -> FolderPlan:
    """Parse one folder's tables and pick its frames (see the module's frame rule)."""
    tables = {
        name: read_table(folder / f"{stem}_{demo}.txt", cols)
        for name, (stem, cols) in TABLES.items()
    }
    rows = {f"{TABLES[n][0]}_{demo}.txt": t.shape[0] for n, t in tables.items()}
    if len(set(rows.values())) != 1:
        raise ReferenceFormatError(f"{folder}: tables disagree on the number of rows: {rows}")
    length = tables["joint"].shape[0]
    num_frames = list_frames(folder)
    if num_frames < length + frame_offset:
        raise ReferenceFormatError(
            f"{folder}: {num_frames} frames for {length} joint rows; frame_offset {frame_offset} "
            f"needs at least {length + frame_offset}"
        )
    frames = [folder / f"{k}.jpeg" for k in range(frame_offset, frame_offset + length)]
    shas = {name: sha256_file(folder / f"{stem}_{demo}.txt") for name, (stem, _) in TABLES.items()}
    return FolderPlan(demo, action, folder, tables, frames, num_frames, frame_offset, shas)


def decode_frame(path: pathlib.Path, size: tuple[int, int] = IMAGE_SIZE) -> np.ndarray:
    """uint8 [H, W, 3] from a JPEG, checked (`check_frame`); errors name the file."""
    return read_frame(path, size)[0]


def read_frame(path: pathlib.Path, size: tuple[int, int] = IMAGE_SIZE) -> tuple[np.ndarray, str]:
    """(uint8 [H, W, 3], sha256 of the file) of a JPEG, decoded in full and checked."""
    try:
        data = path.read_bytes()
        with Image.open(io.BytesIO(data)) as im:
            im.verify()
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            if im.mode != "RGB":
                raise ReferenceFormatError(f"{path}: image mode {im.mode}, expected RGB")
            if im.size != (size[1], size[0]):
                raise ReferenceFormatError(
                    f"{path}: image is {im.size[0]}x{im.size[1]} (WxH), expected "
                    f"{size[1]}x{size[0]}"
                )
            frame = np.asarray(im, dtype=np.uint8)
    except (OSError, SyntaxError, ValueError) as err:
        if isinstance(err, ReferenceFormatError):
            raise
        raise ReferenceFormatError(f"{path}: unreadable image ({err})") from err
    problem = jpeg_structure_problem(data) or frame_problem(frame)
    if problem:
        raise ReferenceFormatError(f"{path}: damaged image ({problem})")
    return frame, hashlib.sha256(data).hexdigest()


def jpeg_structure_problem(data: bytes) -> str | None:
    """What breaks the JPEG marker structure of ``data`` (None if it holds): SOI, header
    segments, then entropy-coded data in which every 0xFF is stuffed (0xFF00) or a restart
    marker in order, up to an EOI that ends the file."""
    n = len(data)
    if data[:2] != b"\xff\xd8":
        return "no start-of-image marker"
    i = 2
    while i + 4 <= n:
        if data[i] != 0xFF:
            return f"no marker at byte {i}"
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0xD9) or 0xD0 <= marker <= 0xD7:
            return f"marker FF{marker:02X} before the scan at byte {i}"
        end = i + 2 + int.from_bytes(data[i + 2 : i + 4], "big")
        if marker == 0xDA:
            return _scan_problem(data, end)
        i = end
    return "no scan"


def _scan_problem(data: bytes, j: int) -> str | None:
    n, restart = len(data), 0
    while True:
        k = data.find(b"\xff", j)
        if k < 0 or k + 1 >= n:
            return "no end-of-image marker"
        marker = data[k + 1]
        if marker == 0x00:
            j = k + 2
        elif 0xD0 <= marker <= 0xD7:
            if marker != 0xD0 + restart % 8:
                return f"restart marker out of order at byte {k}"
            restart, j = restart + 1, k + 2
        elif marker == 0xD9:
            return None if k + 2 == n else f"{n - k - 2} bytes after the end-of-image marker"
        elif marker in (0xC4, 0xDA, 0xDD) or 0xE0 <= marker <= 0xEF or marker == 0xFE:
            return None  # another scan follows (progressive JPEG): not checked further
        else:
            return f"marker FF{marker:02X} inside the image data at byte {k}"


def frame_problem(frame: np.ndarray) -> str | None:
    """What makes a decoded uint8 [H, W, C] frame look damaged (None if nothing): mostly one
    flat value, or 8x8 block edges much stronger than inside blocks."""
    pixels = frame.reshape(-1, frame.shape[-1]).astype(np.uint32)
    packed = pixels[:, 0]
    for c in range(1, pixels.shape[1]):  # one integer per pixel value: a 1D unique (fast)
        packed = (packed << 8) | pixels[:, c]
    flat = np.unique(packed, return_counts=True)[1].max() / packed.size
    if flat > FLAT_FRACTION:
        return f"{flat:.0%} of its pixels have one value"
    ratio = block_edge_ratio(frame)
    if ratio > BLOCK_EDGE_RATIO:
        return (
            f"8x8 block edges are {ratio:.2f}x as strong as the image inside blocks "
            f"(> {BLOCK_EDGE_RATIO}), as when the JPEG data is desynchronised"
        )
    return None


def block_edge_ratio(frame: np.ndarray, block: int = 8) -> float:
    """Mean |step| across 8x8 block edges over the largest mean |step| at any other of the 8
    column/row phases (of the grey image). A desynchronised JPEG has steps at every block
    edge; a sharp edge in the picture that happens to fall on a block boundary has its other
    side at another phase, so a clean frame stays near 1."""
    g = frame[..., 0].astype(np.int32)  # grey x channels (the scale cancels in the ratio);
    for c in range(1, frame.shape[-1]):  # channel by channel: numpy is slow over a 3-long axis
        g = g + frame[..., c]
    phases = np.zeros(block)
    for d in (np.abs(np.diff(g, axis=1)), np.abs(np.diff(g, axis=0)).T):
        for p in range(block):
            phases[p] += d[:, p::block].mean()
    return float(phases[block - 1] / max(np.delete(phases, block - 1).max(), 1e-6))


def build_episode(plan: FolderPlan, pool: concurrent.futures.Executor) -> Episode:
    """Decode the plan's frames (in the pool) and assemble the Episode."""
    decoded = list(pool.map(read_frame, plan.frames))
    images = np.stack([frame for frame, _ in decoded])
    sources = {f"{TABLES[n][0]}_{plan.demo}.txt": sha for n, sha in plan.table_sha256.items()}
    sources.update({p.name: sha for p, (_, sha) in zip(plan.frames, decoded, strict=True)})
    dropped_after = plan.num_frames - plan.length - plan.frame_offset
    info = {
        "demo": plan.demo,
        "source_folder": f"{plan.demo}/{plan.folder_action}",
        "source_action": plan.folder_action,
        "num_frames": plan.num_frames,
        "frame_offset": plan.frame_offset,
        "frames_dropped": plan.num_frames - plan.length,
        "frames_dropped_before": plan.frame_offset,
        "frames_dropped_after": dropped_after,
        "source_sha256": sources,
    }
    return Episode({"image": images, **plan.tables}, ACTIONS[plan.folder_action], None, info)


def splits_by_demo(
    demos: list[int], split_demos: Mapping[str, Iterable[int]]
) -> dict[str, list[int]]:
    """Episode indices per split from each episode's demo id; every demo must be in one split."""
    owner: dict[int, str] = {}
    for name, ids in split_demos.items():
        for d in ids:
            if d in owner:
                raise ValueError(f"demo {d} is in splits '{owner[d]}' and '{name}'")
            owner[d] = name
    out: dict[str, list[int]] = {name: [] for name in split_demos}
    for i, d in enumerate(demos):
        if d not in owner:
            raise ReferenceFormatError(f"demo {d} is in no split of {dict(split_demos)}")
        out[owner[d]].append(i)
    return out


def import_reference(
    src: str | os.PathLike,
    out: str | os.PathLike,
    overwrite: bool = False,
    frame_offset: int = FRAME_OFFSET,
    workers: int = 2,
    progress: bool = True,
    split_demos: Mapping[str, Iterable[int]] = REFERENCE_SPLITS,
) -> Dataset:
    """Convert the published tree at `src` into a dataset at `out`; returns it loaded.

    All tables are parsed and checked before any image is decoded. The dataset is built in a
    hidden sibling of `out` and moved there only when complete: on any error nothing is left at
    `out` (an existing dataset there survives; it is replaced only with overwrite=True). `out`
    is locked for the whole import (a second import to it fails at once), and what a killed
    import left beside it is tidied first. Replacing an earlier import logs which source files
    changed (`source_changes`).
    """
    src, out = pathlib.Path(src), pathlib.Path(out)
    if frame_offset < 0:
        raise ValueError(f"frame_offset must be >= 0, got {frame_offset}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    with locks.locked(out, "dataset"):
        clean_leftovers(out, "dataset")
        if out.exists() and not out.is_dir():
            raise FileExistsError(f"{out}: is a file, not a dataset directory")
        if out.exists() and not overwrite and any(out.iterdir()):
            raise FileExistsError(f"{out}: already exists; pass overwrite=True to replace it")
        previous = _previous_sources(out)
        ds = _import(src, out, overwrite, frame_offset, workers, progress, split_demos)
    if previous is not None:
        report = source_changes(previous, _sources_of(ds.metadata))
        _log.warning("re-import of %s: %s", out, report)
    return ds


def _import(src, out, overwrite, frame_offset, workers, progress, split_demos) -> Dataset:
    split_demos = {name: sorted(int(d) for d in ids) for name, ids in split_demos.items()}
    plans = [plan_folder(d, a, p, frame_offset) for d, a, p in discover(src)]
    splits = splits_by_demo([p.demo for p in plans], split_demos)
    scene = {
        "name": "DMBN authors' published data (data2020)",
        "robot": "UR10-type arm with a three-finger hand",
        "object": "small yellow cylinder on a dark table",
        "camera": "looks over the robot's base at the table",
        "image_size": list(IMAGE_SIZE),
        "actions": dict(ACTIONS),
        "frame_offset": frame_offset,
        "frame_rule": "step r = table row r = frame r + frame_offset; other frames dropped",
        "split_rule": {name: [min(ids), max(ids)] for name, ids in split_demos.items() if ids},
    }
    source = f"DMBN authors' published data (data2020) from {src.resolve()}"
    with (
        DatasetWriter(
            out, source=source, scene=scene, overwrite=overwrite, atomic=True, lock=False
        ) as writer,  # import_reference holds the lock of out
        concurrent.futures.ThreadPoolExecutor(workers) as pool,
    ):
        shown = bar(len(plans), desc="import", unit="episode", disable=not progress)
        for plan in plans:
            writer.add(build_episode(plan, pool))
            if shown is not None:
                shown.update(1)
        if shown is not None:
            shown.close()
        writer.set_splits(splits)
    return load_dataset(out)


def _sources_of(meta: Mapping) -> dict[str, str]:
    """'<demo>/<action>/<file>' -> sha256 of the source files recorded in a dataset's metadata."""
    out = {}
    for entry in meta.get("episodes", []):
        info = entry.get("info", {})
        folder = info.get("source_folder", "")
        for name, sha in (info.get("source_sha256") or {}).items():
            out[f"{folder}/{name}"] = sha
    return out


def _previous_sources(out: pathlib.Path) -> dict[str, str] | None:
    """Source hashes of an earlier import at ``out`` (None: none there, or not recorded)."""
    if not (out / "metadata.json").is_file():
        return None
    try:
        sources = _sources_of(read_metadata(out))
    except ValueError:  # not a complete dataset of ours: nothing to compare with
        return None
    return sources or None


def source_changes(before: Mapping[str, str], after: Mapping[str, str], shown: int = 5) -> str:
    """One line on which source files differ between two imports (names relative to src)."""
    changed = sorted(k for k in before.keys() & after.keys() if before[k] != after[k])
    added, removed = sorted(after.keys() - before.keys()), sorted(before.keys() - after.keys())
    if not (changed or added or removed):
        return f"the {len(after)} source files are unchanged since the previous import"
    parts = []
    for what, names in (("changed", changed), ("new", added), ("no longer used", removed)):
        if names:
            more = f", ... ({len(names) - shown} more)" if len(names) > shown else ""
            parts.append(f"{len(names)} {what} ({', '.join(names[:shown])}{more})")
    return "source files since the previous import: " + "; ".join(parts)


def frame_report(ds: Dataset) -> str:
    """One line on the frames that were dropped by the frame rule."""
    infos = ds.infos
    before = sum(i.get("frames_dropped_before", 0) for i in infos)
    after = [i.get("frames_dropped_after", 0) for i in infos]
    extra = [f"{i['source_folder']}:{a}" for i, a in zip(infos, after, strict=True) if a]
    return (
        f"frames: {int(ds.lengths.sum())} used, {before + sum(after)} dropped "
        f"({before} before the first joint row, {sum(after)} after the last, in "
        f"{len(extra)} folders: {', '.join(extra) or '-'})"
    )
