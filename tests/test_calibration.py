"""Calibration to the published frames: base pose, camera, object size (envs/calibration.py).

Synthetic checks: points and masks made with a known camera / base / cylinder must give them
back. On the published data (skipped without it): the base fit picks the UR5 over the UR10.
"""

import math

import numpy as np
import pytest

from envs import calibration as cal
from envs import robot
from envs.scene import lookat_xyaxes

SIZE = 128


def _camera(pos, target, fovy) -> cal.Camera:
    axes = lookat_xyaxes(np.asarray(pos, float), np.asarray(target, float))
    rot = np.stack([axes[:3], axes[3:], np.cross(axes[:3], axes[3:])], 1)
    return cal.Camera(np.asarray(pos, float), rot, fovy, SIZE)


TRUE = _camera((0.06, -0.1, 1.06), (0.47, -0.1, 0.1), 57.0)


def _scene_points(rng, n=400):
    """Object centres on a table patch (z = 0.1) plus some lifted ones, base frame."""
    xy = rng.uniform([0.25, -0.35], [0.7, 0.15], (n, 2))
    z = np.where(rng.uniform(size=n) < 0.15, rng.uniform(0.1, 0.4, n), 0.1)
    return np.c_[xy, z]


def _raster(poly: np.ndarray) -> np.ndarray:
    """bool [SIZE, SIZE]: pixels whose centres lie inside the convex polygon [K, 2] (either
    orientation) -- an exact half-coverage rasterizer."""
    rows, cols = np.mgrid[:SIZE, :SIZE] + 0.5
    p = np.stack([cols.ravel(), rows.ravel()], 1)
    edge = np.roll(poly, -1, axis=0) - poly
    side = edge[:, 0] * (p[:, None, 1] - poly[:, 1]) - edge[:, 1] * (p[:, None, 0] - poly[:, 0])
    inside = np.all(side >= 0, axis=1) | np.all(side <= 0, axis=1)
    return inside.reshape(SIZE, SIZE)


def _table_borders(cam: cal.Camera, extents, z: float) -> dict[str, np.ndarray]:
    """Border pixels of a table rectangle (x from 0 to x_far, y_right..y_left) at height z."""
    x_far, y_left, y_right = extents
    corners = np.array(
        [[0.0, y_right, z], [0.0, y_left, z], [x_far, y_left, z], [x_far, y_right, z]]
    )
    uv, _ = cam.project(corners)
    return cal.table_borders(_raster(uv))


def test_camera_projection_and_rays_agree():
    pts = _scene_points(np.random.default_rng(0), 20)
    uv, depth = TRUE.project(pts)
    assert np.all(depth > 0) and np.all((uv > 0) & (uv < SIZE))
    # the ray through a point's pixel passes through the point
    rays = TRUE.ray(uv)
    along = (pts - TRUE.pos) - ((pts - TRUE.pos) * rays).sum(1, keepdims=True) * rays
    np.testing.assert_allclose(np.linalg.norm(along, axis=1), 0, atol=1e-9)
    np.testing.assert_allclose(cal.cast_to_plane(TRUE, uv, 0.1)[pts[:, 2] == 0.1][:, :2],
                               pts[pts[:, 2] == 0.1][:, :2], atol=1e-9)  # fmt: skip


def test_fit_camera_recovers_a_known_camera_from_noisy_points():
    rng = np.random.default_rng(1)
    pts = _scene_points(rng)
    uv, _ = TRUE.project(pts)
    uv += rng.normal(0, 0.2, uv.shape)
    guess = _camera((0.0, -0.05, 1.2), (0.45, -0.1, 0.1), 45.0)
    fit = cal.fit_camera(pts, uv, SIZE, guess)
    assert fit.median_px < 0.3
    np.testing.assert_allclose(fit.camera.pos, TRUE.pos, atol=0.01)
    assert fit.camera.fovy_deg == pytest.approx(TRUE.fovy_deg, abs=0.5)
    np.testing.assert_allclose(fit.camera.rot, TRUE.rot, atol=0.01)


def test_fit_camera_with_silhouettes_and_table_edges():
    """Object centroids of a cylinder and the table's edges: the path the command takes."""
    rng = np.random.default_rng(2)
    radius, half = 0.05, 0.06
    pts = _scene_points(rng, 80)
    pix = cal.silhouette_centroids(TRUE, pts, radius, half) + rng.normal(0, 0.1, (80, 2))
    borders = _table_borders(TRUE, (0.95, 0.35, -0.55), 0.1 - half)
    guess = _camera((-0.05, -0.12, 1.2), (0.45, -0.1, 0.1), 48.0)
    fit = cal.fit_camera(pts, pix, SIZE, guess, (radius, half), (0.1 - half, borders))
    np.testing.assert_allclose(fit.camera.pos, TRUE.pos, atol=0.02)
    assert fit.camera.fovy_deg == pytest.approx(TRUE.fovy_deg, abs=1.0)
    np.testing.assert_allclose(fit.table, (0.95, 0.35, -0.55), atol=0.02)
    assert np.median(np.abs(fit.table_residuals)) < 0.5
    # the field of view held fixed: the pose alone is fitted
    held = cal.fit_camera(pts[:30], pix[:30], SIZE, fit.camera, (radius, half), fovy_deg=50.0)
    assert held.camera.fovy_deg == 50.0


def test_object_size_from_its_silhouettes():
    rng = np.random.default_rng(3)
    radius, half = 0.045, 0.06
    centres = _scene_points(rng, 40) * [1, 1, 0] + [0, 0, 0.1]
    masks = [_raster(hull) for hull in cal._hulls(TRUE, centres, radius, half, 64)]
    r, h, stats = cal.fit_object_size(TRUE, centres, np.stack(masks))
    assert r == pytest.approx(radius, rel=0.08) and h == pytest.approx(half, rel=0.12)
    assert stats["area_ratio"] == pytest.approx(1.0, abs=0.05)


def test_fit_base_pose_recovers_base_and_tool():
    rng = np.random.default_rng(4)
    q = rng.uniform(-2, 2, (60, 6))
    pos, yaw, tool = np.array([0.1, 0.47, 0.875]), -1.57, 0.043
    ends = cal.endpoint_model(q, pos, yaw, tool) + rng.normal(0, 1e-4, (60, 3))
    base = cal.fit_base_pose(q, ends)
    np.testing.assert_allclose(base.pos, pos, atol=1e-3)
    assert base.yaw == pytest.approx(yaw, abs=2e-3) and base.tool == pytest.approx(tool, abs=1e-3)
    assert base.rms < 5e-4
    np.testing.assert_allclose(base.to_base(base.pos + [0, 0, 0.2]), [0, 0, 0.2], atol=1e-12)
    with pytest.raises(ValueError, match="matching rows"):
        cal.fit_base_pose(q[:3], ends[:3])


def test_flange_transform_follows_the_dh_table_with_offsets():
    q = np.array([0.3, -0.2, 0.9, -1.1, 0.5, 0.7])
    t = robot.flange_transform(q)[0]
    expected = np.eye(4)
    for i in range(6):
        expected = expected @ robot.dh_transform(
            q[i] + robot.JOINT_OFFSETS[i], robot.UR5_D[i], robot.UR5_A[i], robot.UR5_ALPHA[i]
        )
    np.testing.assert_allclose(t, expected, atol=1e-12)
    # CoppeliaSim's zero: the arm stands upright (shoulder height + both links + wrist)
    up = robot.flange_transform(np.zeros(6))[0][:3, 3]
    assert up[2] == pytest.approx(robot.UR5_D[0] - robot.UR5_A[1] - robot.UR5_A[2] + robot.UR5_D[4])


def test_masks_and_centroids():
    img = np.zeros((2, 16, 16, 3), np.uint8)
    img[0, 4:8, 2:6] = (240, 240, 110)  # lit top face: yellow
    img[0, 10:12, 10:12] = (250, 250, 250)  # white hand: not yellow
    img[1, :, :] = (45, 45, 45)  # table
    m = cal.yellow_mask(img)
    c, n = cal.mask_centroids(m)
    assert n.tolist() == [16, 0]
    np.testing.assert_allclose(c[0], [4.0, 6.0])  # (column, row) of the block's centre
    assert cal.table_mask(img)[1].all() and not cal.table_mask(img)[0].any()
    blue = cal.object_mask(np.full((1, 2, 2, 3), (25, 75, 230), np.uint8), (0.1, 0.3, 0.9, 1))
    assert blue.all()
    np.testing.assert_array_equal(cal.fully_visible(np.array([200, 190, 100, 3]), 128),
                                  [True, True, False, False])  # fmt: skip


def test_published_base_fit_prefers_ur5(reference_data_dir):
    folders = list(cal.read_folders(reference_data_dir, demos={0, 20}, with_images=False))
    q = np.concatenate([f.joint[:, :6] for f in folders])
    e = np.concatenate([f.endpoint[:, :3] for f in folders])
    ur5 = cal.fit_base_pose(q, e)
    ur10 = cal.fit_base_pose(q, e, (robot.UR10_D, robot.UR10_A))
    assert ur5.rms < 1e-3 < 0.01 < ur10.rms
    assert abs(math.remainder(ur5.yaw + math.pi / 2, 2 * math.pi)) < 0.01  # faces -y
