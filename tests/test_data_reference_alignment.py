"""The frame/joint offset measurement finds a known offset in rendered synthetic folders."""

import numpy as np
import pytest
from PIL import Image

from dmbn_jax.data.reference_alignment import (
    OFFSETS,
    format_alignment,
    measure_alignment,
    motion_correlations,
    object_fit_residuals,
)

SIZE = 64


def _render(arm_x: float, obj_xy: np.ndarray) -> np.ndarray:
    """uint8 [64, 64, 3]: a gray Gaussian blob (the arm) and a yellow 6x6 square (the object)."""
    img = np.full((SIZE, SIZE, 3), 20.0)
    rr, cc = np.mgrid[:SIZE, :SIZE]
    blob = 200 * np.exp(-((rr - 48) ** 2 + (cc - arm_x) ** 2) / (2 * 4.0**2))
    img += blob[..., None]
    r, c = np.round(obj_xy).astype(int)
    img[r : r + 6, c : c + 6] = (250, 250, 10)
    return np.clip(img, 0, 255).astype(np.uint8)


def _folder_arrays(rng, rows: int, true_offset: int):
    """States s_j, j = -true_offset..rows-1; frame k renders s_(k - true_offset)."""
    n = rows + true_offset
    speed = rng.uniform(0.05, 1.5, n)
    arm = 8 + np.cumsum(speed)
    arm *= 48 / arm.max()
    obj = np.zeros((n, 2))
    obj[:, 0] = 12
    obj[:, 1] = 10 + np.clip(np.cumsum(rng.uniform(0, 2.0, n)) - 10, 0, 40)
    # rows + 1 frames, as in the published folders (the last repeats when there is no state)
    frames = np.stack([_render(arm[min(k, n - 1)], obj[min(k, n - 1)]) for k in range(rows + 1)])
    joint = np.zeros((rows, 7))
    joint[:, 0] = arm[true_offset:]
    object_pos = np.c_[obj[true_offset:] / 100, np.full(rows, 0.915)]
    return frames, joint, object_pos


def test_measures_pick_the_true_offset():
    rng = np.random.default_rng(0)
    frames, joint, object_pos = _folder_arrays(rng, rows=40, true_offset=1)
    best = OFFSETS.index(1)
    assert int(np.argmax(motion_correlations(frames, joint))) == best
    assert int(np.argmin(object_fit_residuals(frames, object_pos))) == best
    frames0, joint0, object_pos0 = _folder_arrays(rng, rows=40, true_offset=0)
    assert int(np.argmax(motion_correlations(frames0, joint0))) == OFFSETS.index(0)
    assert int(np.argmin(object_fit_residuals(frames0, object_pos0))) == OFFSETS.index(0)


def test_invisible_object_gives_nan():
    frames = np.zeros((12, SIZE, SIZE, 3), np.uint8)
    assert np.isnan(object_fit_residuals(frames, np.zeros((11, 3)))).all()


@pytest.mark.parametrize("true_offset", [0, 1])
def test_measure_alignment_on_a_tree(tmp_path, true_offset):
    rng = np.random.default_rng(1)
    for demo in (0, 1):
        for action in ("grasp", "move"):
            folder = tmp_path / str(demo) / action
            folder.mkdir(parents=True)
            frames, joint, object_pos = _folder_arrays(rng, 30, true_offset)
            frames = np.stack([np.kron(f, np.ones((2, 2, 1), np.uint8)) for f in frames])  # 128px
            for k, f in enumerate(frames):
                Image.fromarray(f).save(folder / f"{k}.jpeg", quality=95)
            np.savetxt(folder / f"joint_{demo}.txt", joint)
            np.savetxt(folder / f"endpoint_{demo}.txt", np.zeros((30, 7)))
            np.savetxt(folder / f"object_{demo}.txt", object_pos)
    result = measure_alignment(tmp_path)
    assert result["motion"].shape == (4, len(OFFSETS))
    best = OFFSETS.index(true_offset)
    assert (np.argmax(result["motion"], axis=1) == best).all()
    assert (np.nanargmin(result["object"], axis=1) == best).all()
    table = format_alignment(result)
    assert "motion over 4 folders" in table and len(table.splitlines()) == 2 + len(OFFSETS)
