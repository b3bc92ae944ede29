"""Importer of the published data2020 layout: synthetic trees, malformed input, the real data."""

import pathlib
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from dmbn_jax.data import load_dataset
from dmbn_jax.data.reference_import import (
    ReferenceFormatError,
    decode_frame,
    frame_report,
    import_reference,
)
from dmbn_jax.io.checksums import sha256_file

REPO = pathlib.Path(__file__).resolve().parents[1]
SPLITS = {"train": [0, 1], "test": [2]}


def _save_jpeg(path, rng, size=(128, 128), mode="RGB"):
    shape = (size[1], size[0], 3) if mode == "RGB" else (size[1], size[0])
    Image.fromarray(rng.integers(0, 256, shape, dtype=np.uint8), mode).save(path, quality=90)


def _write_folder(folder, demo, rows, frames, rng):
    folder.mkdir(parents=True)
    np.savetxt(folder / f"joint_{demo}.txt", rng.normal(size=(rows, 7)), fmt="%.14g")
    np.savetxt(folder / f"endpoint_{demo}.txt", rng.normal(size=(rows, 7)), fmt="%.14g")
    np.savetxt(folder / f"object_{demo}.txt", rng.normal(size=(rows, 3)), fmt="%.14g")
    for k in range(frames):
        _save_jpeg(folder / f"{k}.jpeg", rng)


def make_tree(root, demos=(0, 1, 2), extra=None, seed=0):
    """Published layout: <demo>/<grasp|move>/ with T rows and T + 1 (+ extra) frames."""
    rng = np.random.default_rng(seed)
    extra = extra or {}
    lengths = {}
    for d in demos:
        for j, action in enumerate(("grasp", "move")):
            t = 3 + (d + 2 * j) % 4
            lengths[(d, action)] = t
            _write_folder(root / str(d) / action, d, t, t + 1 + extra.get((d, action), 0), rng)
    (root / "README.txt").write_text("stray file, ignored")
    return lengths


@pytest.fixture
def tree(tmp_path):
    src = tmp_path / "data2020"
    lengths = make_tree(src, extra={(1, "grasp"): 3})
    return src, lengths


def test_import_synthetic_tree(tree, tmp_path):
    src, lengths = tree
    ds = import_reference(src, tmp_path / "out", progress=False, split_demos=SPLITS)
    assert ds.num_episodes == 6
    order = [(0, "grasp"), (0, "move"), (1, "grasp"), (1, "move"), (2, "grasp"), (2, "move")]
    assert ds.actions == ["grasp", "push"] * 3
    np.testing.assert_array_equal(ds.lengths, [lengths[k] for k in order])
    assert np.isnan(ds.thetas).all()
    assert ds.splits == {"train": [0, 1, 2, 3], "test": [4, 5]}
    assert set(ds.modalities) == {"image", "joint", "ee_pose", "object_pos"}
    assert ds.modalities["image"] == {"shape": [128, 128, 3], "dtype": "uint8"}
    assert ds.modalities["ee_pose"] == {"shape": [7], "dtype": "float32"}
    assert ds.modalities["object_pos"] == {"shape": [3], "dtype": "float32"}
    assert ds.metadata["scene"]["frame_offset"] == 1
    for i, (d, action) in enumerate(order):
        ep, folder = ds.episode(i), src / str(d) / action
        assert ep.info["demo"] == d and ep.info["source_action"] == action
        for name, stem in [("joint", "joint"), ("ee_pose", "endpoint"), ("object_pos", "object")]:
            want = np.loadtxt(folder / f"{stem}_{d}.txt").astype(np.float32)
            np.testing.assert_array_equal(ep.arrays[name], want)
        # step r is frame r + 1 (frame_offset 1)
        for r in (0, ep.length - 1):
            np.testing.assert_array_equal(
                ep.arrays["image"][r], decode_frame(folder / f"{r + 1}.jpeg")
            )
        extra = 3 if (d, action) == (1, "grasp") else 0
        assert ep.info["frames_dropped_before"] == 1
        assert ep.info["frames_dropped_after"] == extra
        assert ep.info["num_frames"] == ep.length + 1 + extra
    assert "1/grasp:3" in frame_report(ds) and "in 1 folders" in frame_report(ds)


def test_frame_offset_zero_keeps_first_frames(tree, tmp_path):
    src, _ = tree
    ds = import_reference(src, tmp_path / "out", frame_offset=0, progress=False, split_demos=SPLITS)
    ep = ds.episode(2)  # demo 1 grasp
    np.testing.assert_array_equal(ep.arrays["image"][0], decode_frame(src / "1/grasp/0.jpeg"))
    assert ep.info["frames_dropped_before"] == 0 and ep.info["frames_dropped_after"] == 4


def test_reference_splits_by_demo(tmp_path):
    make_tree(tmp_path / "src", demos=(3, 41, 47))
    ds = import_reference(tmp_path / "src", tmp_path / "out", progress=False)
    assert ds.splits == {"train": [0, 1], "val": [2, 3], "test": [4, 5]}
    assert [ds.episode(i).info["demo"] for i in range(6)] == [3, 3, 41, 41, 47, 47]
    make_tree(tmp_path / "src2", demos=(50,))
    with pytest.raises(ReferenceFormatError, match="demo 50 is in no split"):
        import_reference(tmp_path / "src2", tmp_path / "out2", progress=False)
    assert not (tmp_path / "out2").exists()


def _rewrite(path, fn):
    path.write_text(fn(path.read_text()))


def scene_frame(seed=0) -> np.ndarray:
    """A frame like the published ones: dark background, grey table, yellow object, an arm."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:128, 0:128]
    img = np.zeros((128, 128, 3), np.uint8)
    img[(y > 30) & (np.abs(x - 64) < 20 + 0.4 * (y - 30))] = 45
    cy, cx = rng.integers(40, 90, 2)
    img[(y - cy) ** 2 + (x - cx) ** 2 < 80] = (230, 210, 30)
    img[(np.abs(x - 70 - 0.3 * (y - 100)) < 6) & (y > 90)] = (150, 150, 160)
    return np.clip(img.astype(int) + rng.integers(-3, 4, img.shape), 0, 255).astype(np.uint8)


def _flip_middle(path, count=16):
    """Invert ``count`` bytes in the middle of a file (same size: it still looks like a JPEG)."""
    data = bytearray(path.read_bytes())
    for i in range(len(data) // 2, len(data) // 2 + count):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _damaged_scene(path):
    Image.fromarray(scene_frame()).save(path, quality=90)
    _flip_middle(path)


def _flat_frame(path):
    img = np.full((128, 128, 3), 45, np.uint8)
    img[:8] = np.random.default_rng(0).integers(0, 256, (8, 128, 3))  # 94% one value
    Image.fromarray(img).save(path, quality=100)


MALFORMED = {
    "missing joint file": (
        lambda s: (s / "1/move/joint_1.txt").unlink(),
        FileNotFoundError,
        "1/move/joint_1.txt",
        "missing",
    ),
    "wrong columns": (
        lambda s: np.savetxt(s / "2/grasp/endpoint_2.txt", np.zeros((3, 6))),
        ReferenceFormatError,
        "2/grasp/endpoint_2.txt",
        "6 columns, expected 7",
    ),
    "ragged rows": (
        lambda s: _rewrite(s / "0/move/object_0.txt", lambda t: t + "1 2\n"),
        ReferenceFormatError,
        "0/move/object_0.txt",
        "not a table",
    ),
    "nan in table": (
        lambda s: _rewrite(s / "0/grasp/joint_0.txt", lambda t: "nan " + t.split(" ", 1)[1]),
        ReferenceFormatError,
        "0/grasp/joint_0.txt",
        "NaN",
    ),
    "row count mismatch": (
        lambda s: _rewrite(s / "1/grasp/object_1.txt", lambda t: t.split("\n", 1)[1]),
        ReferenceFormatError,
        "1/grasp",
        "disagree on the number of rows",
    ),
    "unreadable image": (
        lambda s: (s / "2/move/2.jpeg").write_bytes(b"not a jpeg at all"),
        ReferenceFormatError,
        "2/move/2.jpeg",
        "unreadable image",
    ),
    "truncated image": (
        lambda s: (s / "2/move/1.jpeg").write_bytes((s / "2/move/1.jpeg").read_bytes()[:400]),
        ReferenceFormatError,
        "2/move/1.jpeg",
        "unreadable image",
    ),
    "flipped bytes, same size": (
        lambda s: _damaged_scene(s / "2/move/2.jpeg"),
        ReferenceFormatError,
        "2/move/2.jpeg",
        "damaged image (8x8 block edges are",
    ),
    "mostly one flat value": (
        lambda s: _flat_frame(s / "1/grasp/2.jpeg"),
        ReferenceFormatError,
        "1/grasp/2.jpeg",
        "of its pixels have one value",
    ),
    "bytes after the end marker": (
        lambda s: (s / "0/grasp/1.jpeg").write_bytes((s / "0/grasp/1.jpeg").read_bytes() + b"xx"),
        ReferenceFormatError,
        "0/grasp/1.jpeg",
        "2 bytes after the end-of-image marker",
    ),
    "wrong image size": (
        lambda s: _save_jpeg(s / "2/grasp/3.jpeg", np.random.default_rng(0), size=(64, 64)),
        ReferenceFormatError,
        "2/grasp/3.jpeg",
        "expected 128x128",
    ),
    "grayscale image": (
        lambda s: _save_jpeg(s / "2/grasp/1.jpeg", np.random.default_rng(0), mode="L"),
        ReferenceFormatError,
        "2/grasp/1.jpeg",
        "mode L",
    ),
    "missing frame": (
        lambda s: (s / "1/move/2.jpeg").unlink(),
        ReferenceFormatError,
        "1/move/2.jpeg",
        "frame is missing",
    ),
    "too few frames": (
        lambda s: (s / "0/move/5.jpeg").unlink(),  # demo 0 move: 5 rows, 6 frames
        ReferenceFormatError,
        "0/move",
        "5 frames for 5 joint rows",
    ),
    "missing action folder": (
        lambda s: [p.unlink() for p in (s / "2/move").iterdir()] and (s / "2/move").rmdir(),
        ReferenceFormatError,
        "2/move",
        "action folder is missing",
    ),
    "unknown action folder": (
        lambda s: (s / "1/jump").mkdir(),
        ReferenceFormatError,
        "1",
        "unknown action folders ['jump']",
    ),
    "non-integer demo": (
        lambda s: (s / "extra").mkdir(),
        ReferenceFormatError,
        "extra",
        "named by an integer",
    ),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_input(tree, tmp_path, case):
    src, _ = tree
    mutate, error, file_part, words = MALFORMED[case]
    mutate(src)
    out = tmp_path / "out"
    with pytest.raises(error) as info:
        import_reference(src, out, progress=False, split_demos=SPLITS)
    assert file_part in str(info.value) and words in str(info.value), str(info.value)
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data2020"]  # no staging left


def test_existing_output(tree, tmp_path):
    src, _ = tree
    out = tmp_path / "out"
    import_reference(src, out, progress=False, split_demos=SPLITS, frame_offset=0)
    with pytest.raises(FileExistsError, match="overwrite"):
        import_reference(src, out, progress=False, split_demos=SPLITS)
    (src / "2/move/3.jpeg").write_bytes(b"broken")  # a failed overwrite keeps the old dataset
    with pytest.raises(ReferenceFormatError):
        import_reference(src, out, overwrite=True, progress=False, split_demos=SPLITS)
    assert load_dataset(out).metadata["scene"]["frame_offset"] == 0
    _save_jpeg(src / "2/move/3.jpeg", np.random.default_rng(1))
    ds = import_reference(src, out, overwrite=True, progress=False, split_demos=SPLITS)
    assert ds.metadata["scene"]["frame_offset"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data2020", "out"]
    with pytest.raises(FileNotFoundError, match="does not exist"):
        import_reference(tmp_path / "nope", tmp_path / "out3", progress=False)


def test_frames_like_the_published_ones_pass_the_checks(tmp_path):
    for seed in range(5):
        Image.fromarray(scene_frame(seed)).save(tmp_path / "f.jpeg", quality=90)
        assert decode_frame(tmp_path / "f.jpeg").shape == (128, 128, 3)


def test_source_hashes_recorded_and_a_reimport_says_what_changed(tree, tmp_path, caplog):
    src, _ = tree
    out = tmp_path / "out"
    ds = import_reference(src, out, progress=False, split_demos=SPLITS)
    info = ds.episode(3).info  # demo 1, move
    assert info["source_sha256"]["joint_1.txt"] == sha256_file(src / "1/move/joint_1.txt")
    assert info["source_sha256"]["1.jpeg"] == sha256_file(src / "1/move/1.jpeg")
    with caplog.at_level("WARNING"):
        import_reference(src, out, overwrite=True, progress=False, split_demos=SPLITS)
    assert "source files are unchanged since the previous import" in caplog.text
    caplog.clear()
    _rewrite(src / "2/move/object_2.txt", lambda t: t.replace("\n", " \n", 1))  # same numbers
    _save_jpeg(src / "0/grasp/2.jpeg", np.random.default_rng(9))
    with caplog.at_level("WARNING"):
        import_reference(src, out, overwrite=True, progress=False, split_demos=SPLITS)
    assert "2 changed (0/grasp/2.jpeg, 2/move/object_2.txt)" in caplog.text


def test_damaged_published_frame_is_refused(reference_data_dir, tmp_path):
    """A published frame with 16 bytes inverted in the middle (caught: see the rates in
    reference_import.py; not every damage is)."""
    frame = tmp_path / "1.jpeg"
    frame.write_bytes((reference_data_dir / "0" / "grasp" / "1.jpeg").read_bytes())
    decode_frame(frame)
    _flip_middle(frame)
    with pytest.raises(ReferenceFormatError, match="damaged image"):
        decode_frame(frame)


def test_command_line(tmp_path):
    src = tmp_path / "data2020"
    make_tree(src, demos=(0, 40, 45))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "experiments.import_reference", f"--src={src}", f"--out={out}"]
    run = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    for words in ["6 episodes", "grasp", "push", "train", "val", "test", "wall time"]:
        assert words in run.stdout
    assert load_dataset(out).num_episodes == 6
    again = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert again.returncode != 0 and "already exists" in again.stderr
    run = subprocess.run([*cmd, "--overwrite"], cwd=REPO, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    check = [*cmd[:4], "--check_alignment"]
    run = subprocess.run(check, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and "motion over" in run.stdout, run.stderr


def test_published_data(reference_data_dir, tmp_path):
    """The real data2020: 100 episodes, T 34..114, the authors' split (one import, ~10 s)."""
    ds = import_reference(reference_data_dir, tmp_path / "ref", progress=False)
    assert ds.num_episodes == 100
    lengths, actions = ds.lengths, np.array(ds.actions)
    assert lengths.min() == 34 and lengths.max() == 114
    assert (lengths[actions == "grasp"].min(), lengths[actions == "grasp"].max()) == (34, 86)
    assert (lengths[actions == "push"].min(), lengths[actions == "push"].max()) == (53, 114)
    assert list(actions[:2]) == ["grasp", "push"] and (actions == "push").sum() == 50
    demos = np.array([info["demo"] for info in ds.infos])
    for name, (lo, hi), n in [
        ("train", (0, 39), 80),
        ("val", (40, 44), 10),
        ("test", (45, 49), 10),
    ]:
        idx = ds.split_indices(name)
        assert len(idx) == n and demos[idx].min() == lo and demos[idx].max() == hi
    extra = {info["demo"] for info in ds.infos if info["frames_dropped_after"] > 0}
    assert extra == {0, 2, 4, 5, 6, 8, 9}
    assert all(info["frames_dropped_before"] == 1 for info in ds.infos)
    ep = ds.episode(9)  # demo 4, move
    folder = reference_data_dir / "4" / "move"
    np.testing.assert_array_equal(ep.arrays["image"][0], decode_frame(folder / "1.jpeg"))
    joint = np.loadtxt(folder / "joint_4.txt").astype(np.float32)
    np.testing.assert_array_equal(ep.arrays["joint"], joint)
    assert ep.arrays["joint"].shape == (ep.length, 7) and ep.arrays["object_pos"].shape[1] == 3
    assert np.allclose(ep.arrays["object_pos"][0, 2], 0.915, atol=0.01)  # on the table
    assert load_dataset(tmp_path / "ref").num_episodes == 100  # validates all checksums
