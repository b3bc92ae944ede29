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
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import pathlib
import re
from collections.abc import Iterable, Mapping

import numpy as np
import tqdm
from PIL import Image

from dmbn_jax.data.reader import Dataset, load_dataset
from dmbn_jax.data.schema import Episode
from dmbn_jax.data.writer import DatasetWriter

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


class ReferenceFormatError(ValueError):
    """The source tree does not follow the published layout; the message names the file."""


@dataclasses.dataclass(frozen=True)
class FolderPlan:
    """One <demo>/<action> folder, its tables parsed, before any image is decoded.

    tables: modality name -> float32 [T, C]. frames: paths of the T frames used, in order.
    """

    demo: int
    folder_action: str
    path: pathlib.Path
    tables: dict[str, np.ndarray]
    frames: list[pathlib.Path]
    num_frames: int
    frame_offset: int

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
    return FolderPlan(demo, action, folder, tables, frames, num_frames, frame_offset)


def decode_frame(path: pathlib.Path, size: tuple[int, int] = IMAGE_SIZE) -> np.ndarray:
    """uint8 [H, W, 3] from a JPEG; errors name the file."""
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode != "RGB":
                raise ReferenceFormatError(f"{path}: image mode {im.mode}, expected RGB")
            if im.size != (size[1], size[0]):
                raise ReferenceFormatError(
                    f"{path}: image is {im.size[0]}x{im.size[1]} (WxH), expected "
                    f"{size[1]}x{size[0]}"
                )
            return np.asarray(im, dtype=np.uint8)
    except (OSError, SyntaxError) as err:
        raise ReferenceFormatError(f"{path}: unreadable image ({err})") from err


def build_episode(plan: FolderPlan, pool: concurrent.futures.Executor) -> Episode:
    """Decode the plan's frames (in the pool) and assemble the Episode."""
    images = np.stack(list(pool.map(decode_frame, plan.frames)))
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
    `out` (an existing dataset there survives; it is replaced only with overwrite=True).
    """
    src, out = pathlib.Path(src), pathlib.Path(out)
    if frame_offset < 0:
        raise ValueError(f"frame_offset must be >= 0, got {frame_offset}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if out.exists() and not overwrite and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f"{out}: already exists; pass overwrite=True to replace it")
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
        DatasetWriter(out, source=source, scene=scene, overwrite=overwrite, atomic=True) as writer,
        concurrent.futures.ThreadPoolExecutor(workers) as pool,
    ):
        for plan in tqdm.tqdm(plans, desc="import", unit="episode", disable=not progress):
            writer.add(build_episode(plan, pool))
        writer.set_splits(splits)
    return load_dataset(out)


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
