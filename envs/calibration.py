"""Our world calibrated to the published frames: robot base, camera, object, table, start pose.

Everything is measured from the published data (data2020, see dmbn_jax/data/reference_import.py):

1. Robot base (`fit_base_pose`): the end-effector positions of ``endpoint_<demo>.txt`` are in
   the simulator's world frame; our UR5 forward kinematics of ``joint_<demo>.txt`` (robot.py)
   is in the base frame. Least squares over the base position, its yaw and the endpoint's
   distance past the flange along the tool axis (5 numbers).
2. Camera (`fit_camera`): MuJoCo's pinhole (square pixels, principal point at the image centre,
   vertical field of view fovy). 2-D points: the yellow object's pixel centroid in frames
   where it is fully visible; 3-D points: its position (``object_<demo>.txt``) in the base
   frame, predicted as the centroid of the cylinder's projected silhouette (the camera sees
   its top, so the centroid sits above the centre's projection; this also fixes the camera's
   height, which the centres alone leave free). Started from a direct linear transform or a
   look-at guess, refined by robust least squares over position, orientation (rotation vector)
   and fovy; alternated with step 3.
3. Object size (`fit_object_size`): the radius and half height whose projected silhouette
   (convex hull of the cylinder's rims, calibrated camera) has the published mask's area and
   width, medians over frames where the object is fully visible.
4. Table (`fit_table`): its dark-grey pixels' left, right and far borders, cast onto the table
   plane through the calibrated camera; the near edge (`table_near`: the published table ends
   a few rows above the image's bottom, black below) cast the same way.

Pixel coordinates are continuous (column, row) from the image's top-left corner: pixel (i, j)
covers [j, j+1) x [i, i+1), its centre is (j + 0.5, i + 0.5). Lengths in metres, angles in
radians unless a name says deg.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
from collections.abc import Iterator

import numpy as np
import scipy.linalg
import scipy.optimize
from scipy.spatial.transform import Rotation

from envs import robot

# Yellow object pixels (uint8 RGB): bright, red ~ green, blue well below both. Looser than
# dmbn_jax.data.reference_alignment's (R, G > 180, B < 90), which drops the object's lit top
# face (about (240, 240, 110)); this one keeps it and still rejects the white hand, grey links
# and their JPEG fringes (measured: B / min(R, G) has its minimum between 0.55 and 0.7).
YELLOW_MIN_RG, YELLOW_MAX_RG_DIFF, YELLOW_MAX_B_RATIO = 110, 40, 0.6
TABLE_GREY = (25, 80)  # table pixels: grey level in this range, near-neutral
VISIBLE_FRACTION = 0.85  # "fully visible": mask >= this fraction of the folder's 95th percentile
MIN_OBJECT_PIXELS = 30  # at 128 x 128


@dataclasses.dataclass(frozen=True)
class BasePose:
    """The robot base in the published world frame, and how well FK explains the endpoints.

    pos [3] (m), yaw (rad; base x axis = world (cos, sin, 0)), tool: endpoint distance past the
    flange along the tool axis (m). rms / max: position residuals (m) over `rows` rows.
    """

    pos: np.ndarray
    yaw: float
    tool: float
    rms: float
    max: float
    rows: int

    def to_base(self, points: np.ndarray) -> np.ndarray:
        """World points [..., 3] -> base frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        d = np.asarray(points, np.float64) - self.pos
        return np.stack(
            [c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1
        )

    def yaw_to_base(self, yaw):
        return np.asarray(yaw) - self.yaw


@dataclasses.dataclass(frozen=True)
class Camera:
    """Pinhole camera in the base frame: pos [3], rot [3, 3] camera-to-base (MuJoCo: looks
    along -z, +y up), fovy_deg, square images of `size` pixels."""

    pos: np.ndarray
    rot: np.ndarray
    fovy_deg: float
    size: int

    @property
    def focal(self) -> float:
        """Focal length in pixels."""
        return 0.5 * self.size / math.tan(math.radians(self.fovy_deg) / 2)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Base-frame points [N, 3] -> (pixels [N, 2] (column, row), depth [N])."""
        local = (np.asarray(points, np.float64) - self.pos) @ self.rot
        depth = -local[:, 2]
        f, c = self.focal, self.size / 2
        return np.stack([c + f * local[:, 0] / depth, c - f * local[:, 1] / depth], 1), depth

    def ray(self, pixels: np.ndarray) -> np.ndarray:
        """Unit rays [N, 3] in the base frame through pixels [N, 2] (column, row)."""
        p = np.asarray(pixels, np.float64)
        f, c = self.focal, self.size / 2
        local = np.stack([(p[:, 0] - c) / f, (c - p[:, 1]) / f, -np.ones(len(p))], 1)
        rays = local @ self.rot.T
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def xyaxes(self) -> np.ndarray:
        """MJCF xyaxes [6] (camera x and y axes in the base frame)."""
        return np.concatenate([self.rot[:, 0], self.rot[:, 1]])


@dataclasses.dataclass(frozen=True)
class CameraFit:
    camera: Camera
    residuals: np.ndarray  # [N] pixels
    inlier: np.ndarray  # [N] bool, points kept after outlier rejection
    table: np.ndarray | None = None  # (x_far, y_left, y_right) in the base frame, if fitted
    table_residuals: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))  # px

    @property
    def median_px(self) -> float:
        return float(np.median(self.residuals))

    @property
    def p90_px(self) -> float:
        return float(np.percentile(self.residuals, 90))


# ---------------------------------------------------------------------------------- pixels


def yellow_mask(images: np.ndarray) -> np.ndarray:
    """uint8 [..., H, W, 3] -> bool [..., H, W]: the yellow object's pixels."""
    x = images.astype(np.int16)
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    rg = np.minimum(r, g)
    return (
        (rg > YELLOW_MIN_RG) & (np.abs(r - g) < YELLOW_MAX_RG_DIFF) & (b < YELLOW_MAX_B_RATIO * rg)
    )


def object_mask(images: np.ndarray, rgba) -> np.ndarray:
    """bool [..., H, W]: pixels of an object of colour `rgba`. A yellow object uses
    `yellow_mask` (the published frames' rule); another colour, pixels whose chromaticity is
    within 0.12 of the colour's and that are not dark."""
    r, g, b = (float(v) for v in rgba[:3])
    if min(r, g) > 0.6 and b < 0.3:
        return yellow_mask(images)
    x = images.astype(np.float32)
    total = x.sum(-1, keepdims=True)
    chroma = x / np.maximum(total, 1.0)
    target = np.array([r, g, b]) / max(r + g + b, 1e-6)
    return (np.abs(chroma - target).max(-1) < 0.12) & (total[..., 0] > 150)


def mask_centroids(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """bool [N, H, W] -> (centroids [N, 2] continuous (column, row), pixel counts [N])."""
    counts = mask.sum(axis=(1, 2))
    rows, cols = np.mgrid[: mask.shape[1], : mask.shape[2]]
    cx = (mask * cols).sum(axis=(1, 2)) / np.maximum(counts, 1) + 0.5
    cy = (mask * rows).sum(axis=(1, 2)) / np.maximum(counts, 1) + 0.5
    return np.stack([cx, cy], 1), counts


def fully_visible(counts: np.ndarray, size: int) -> np.ndarray:
    """bool [N]: frames whose object mask is near the folder's full size (not occluded)."""
    min_pixels = MIN_OBJECT_PIXELS * size * size / 128**2
    if counts.size == 0:
        return np.zeros(0, bool)
    return (counts >= VISIBLE_FRACTION * np.percentile(counts, 95)) & (counts > min_pixels)


def table_mask(images: np.ndarray) -> np.ndarray:
    """uint8 [..., H, W, 3] -> bool [..., H, W]: dark, neutral-grey table pixels."""
    x = images.astype(np.int16)
    grey = x.mean(-1)
    spread = x.max(-1) - x.min(-1)
    return (grey >= TABLE_GREY[0]) & (grey <= TABLE_GREY[1]) & (spread < 12)


# ---------------------------------------------------------------------------------- reading


@dataclasses.dataclass(frozen=True)
class Folder:
    """One published episode: tables [T, C] (rows aligned with the frames) and frames
    uint8 [T, H, W, 3] (frame k = row k - FRAME_OFFSET... as the importer pairs them)."""

    demo: int
    action: str  # 'move' or 'grasp'
    joint: np.ndarray
    endpoint: np.ndarray
    object_pos: np.ndarray
    images: np.ndarray
    first_image: np.ndarray  # the frame before row 0 (the start state)


def read_folders(src: str | pathlib.Path, demos=None, with_images: bool = True) -> Iterator[Folder]:
    """Published episodes under `src` (data2020), frames paired with rows as the importer does.

    Raises FileNotFoundError / ReferenceFormatError (a ValueError) naming a bad file.
    """
    from dmbn_jax.data.reference_import import (  # noqa: PLC0415 (data reader on demand)
        FRAME_OFFSET,
        decode_frame,
        discover,
        plan_folder,
    )

    for demo, action, path in discover(pathlib.Path(src)):
        if demos is not None and demo not in demos:
            continue
        plan = plan_folder(demo, action, path, FRAME_OFFSET)
        images = first = np.zeros((0, 0, 0, 3), np.uint8)
        if with_images:
            images = np.stack([decode_frame(p) for p in plan.frames])
            first = decode_frame(path / "0.jpeg")
        t = plan.tables
        yield Folder(
            demo,
            action,
            t["joint"].astype(np.float64),
            t["ee_pose"].astype(np.float64),
            t["object_pos"].astype(np.float64),
            images,
            first,
        )


# ---------------------------------------------------------------------------------- base pose


def endpoint_model(q: np.ndarray, pos, yaw: float, tool: float, dh=None) -> np.ndarray:
    """World endpoint [N, 3] of joints q [N, 6] for a base at (pos, yaw), `tool` past the flange;
    dh: (d, a) DH lengths (default the UR5's)."""
    t = robot.flange_transform(q, *(dh or (robot.UR5_D, robot.UR5_A)))
    local = t[:, :3, 3] + tool * t[:, :3, 2]
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return local @ rot.T + np.asarray(pos)


def fit_base_pose(joint: np.ndarray, endpoint: np.ndarray, dh=None) -> BasePose:
    """Base pose from joints [N, 6] and published endpoint positions [N, 3] (least squares);
    dh: (d, a) DH lengths of the arm assumed (default the UR5's).

    Started from a few yaws (the problem is periodic in it); the best fit is returned.
    """
    joint, endpoint = np.asarray(joint, np.float64), np.asarray(endpoint, np.float64)
    if joint.shape[0] != endpoint.shape[0] or joint.shape[0] < 5:
        raise ValueError(f"need >= 5 matching rows, got {joint.shape} and {endpoint.shape}")

    def residual(p):
        return (endpoint_model(joint, p[:3], p[3], p[4], dh) - endpoint).ravel()

    best = None
    centre = endpoint.mean(0)
    for yaw0 in np.linspace(-math.pi, math.pi, 8, endpoint=False):
        fit = scipy.optimize.least_squares(residual, np.r_[centre, yaw0, 0.05])
        if best is None or fit.cost < best.cost:
            best = fit
    err = np.linalg.norm(best.fun.reshape(-1, 3), axis=1)
    yaw = (best.x[3] + math.pi) % (2 * math.pi) - math.pi
    return BasePose(
        best.x[:3].copy(),
        float(yaw),
        float(best.x[4]),
        float(np.sqrt(np.mean(err**2))),
        float(err.max()),
        len(err),
    )


def start_pose(first_rows: np.ndarray, second_rows: np.ndarray) -> np.ndarray:
    """The common start joints [7]: rows 0 and 1 of every episode [E, 7] extrapolated back one
    row (row 0 is already in motion), averaged; wrist 2 / wrist 3 and the hand as recorded."""
    back = 2 * np.asarray(first_rows, np.float64) - np.asarray(second_rows, np.float64)
    return back.mean(0)


# ---------------------------------------------------------------------------------- camera


def _dlt(points: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """3x4 projection matrix from >= 6 correspondences (direct linear transform)."""
    rows = []
    for (x, y, z), (u, v) in zip(points, pixels, strict=True):
        p = [x, y, z, 1.0]
        rows.append([*p, 0, 0, 0, 0, *(-u * np.array(p))])
        rows.append([0, 0, 0, 0, *p, *(-v * np.array(p))])
    _, _, vt = np.linalg.svd(np.asarray(rows))
    return vt[-1].reshape(3, 4)


def camera_from_dlt(points: np.ndarray, pixels: np.ndarray, size: int) -> Camera:
    """A first camera guess: DLT, RQ-decomposed into intrinsics and pose, made MuJoCo-like."""
    proj = _dlt(points, pixels)
    k, r = scipy.linalg.rq(proj[:, :3])
    signs = np.diag(np.sign(np.diag(k)))
    k, r = k @ signs, signs @ r
    centre = -np.linalg.solve(proj[:, :3], proj[:, 3])
    if np.linalg.det(r) < 0:
        r = -r
    # OpenCV-like camera (x right, y down, looks along +z) -> MuJoCo (x right, y up, along -z).
    rot = r.T @ np.diag([1.0, -1.0, -1.0])
    if np.linalg.det(rot) < 0:
        rot[:, 0] *= -1
    focal = 0.5 * (abs(k[0, 0]) + abs(k[1, 1])) / abs(k[2, 2])
    fovy = math.degrees(2 * math.atan(0.5 * size / focal))
    cam = Camera(centre, rot, fovy, size)
    if np.median(cam.project(points)[1]) < 0:  # looking away: flip the viewing direction
        cam = Camera(centre, rot @ np.diag([-1.0, 1.0, -1.0]), fovy, size)
    return cam


def _camera_params(cam: Camera) -> np.ndarray:
    return np.r_[cam.pos, Rotation.from_matrix(cam.rot).as_rotvec(), cam.fovy_deg]


def _camera_of(p: np.ndarray, size: int) -> Camera:
    return Camera(p[:3], Rotation.from_rotvec(p[3:6]).as_matrix(), float(p[6]), size)


def _line_distances(cam: Camera, a: np.ndarray, b: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Pixel distances [K] of pixels [K, 2] from the image of the 3-D line through a and b."""
    (pa, pb), depth = cam.project(np.stack([a, b]))
    if np.any(depth <= 0):
        return np.full(len(pixels), 1e3)
    d = pb - pa
    normal = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    return (pixels - pa) @ normal


def table_residuals(
    cam: Camera, extents: np.ndarray, table_z: float, borders: dict[str, np.ndarray]
) -> np.ndarray:
    """Pixel distances of the table's border pixels from its edges' images.

    extents: (x_far, y_left, y_right) of a table aligned with the base axes, top at table_z.
    borders: 'left' / 'right' / 'far' border pixels [K, 2] (see table_borders).
    """
    x_far, y_left, y_right = extents
    lines = {
        "left": ((0.0, y_left), (1.0, y_left)),
        "right": ((0.0, y_right), (1.0, y_right)),
        "far": ((x_far, -1.0), (x_far, 1.0)),
    }
    out = []
    for name, (p, q) in lines.items():
        if len(borders.get(name, ())):
            a, b = np.r_[p, table_z], np.r_[q, table_z]
            out.append(_line_distances(cam, a, b, borders[name]))
    return np.concatenate(out) if out else np.zeros(0)


def initial_table(cam: Camera, table_z: float, borders: dict[str, np.ndarray]) -> np.ndarray:
    """(x_far, y_left, y_right) of the border pixels cast onto the table plane."""
    cast = {k: cast_to_plane(cam, v, table_z) for k, v in borders.items() if len(v)}
    return np.array(
        [
            np.median(cast["far"][:, 0]),
            np.median(cast["left"][:, 1]),
            np.median(cast["right"][:, 1]),
        ]
    )


def fit_camera(
    points: np.ndarray,
    pixels: np.ndarray,
    size: int,
    init: Camera | None = None,
    cylinder: tuple[float, float] | None = None,
    table: tuple[float, dict[str, np.ndarray]] | None = None,
    fovy_deg: float | None = None,
    outlier_px: float = 6.0,
) -> CameraFit:
    """Camera (pose, fovy) from base-frame points [N, 3] and their pixels [N, 2].

    cylinder: (radius, half height) of an upright cylinder centred at each point, whose
    silhouette centroid is what `pixels` measured; None: the points themselves. (Without it,
    raising every point and the camera alike changes nothing: the object's centres alone fix
    the camera's height only up to the offset of the visible centroid.)
    table: (table_z, border pixels) adds the table's straight edges (a rectangle aligned with
    the base axes, extents fitted too): the object's positions cover a small patch of the
    table, which leaves distance and focal length nearly interchangeable; the edges' convergence
    across the whole image fixes them.
    fovy_deg: hold the field of view at this value (the pose alone is fitted).
    Robust (soft-L1) least squares, then one refit without the points off by > outlier_px.
    """
    points, pixels = np.asarray(points, np.float64), np.asarray(pixels, np.float64)
    if len(points) < 8:
        raise ValueError(f"need >= 8 point correspondences to fit a camera, got {len(points)}")
    cam = init or camera_from_dlt(points, pixels, size)

    def predict(c: Camera, pts: np.ndarray) -> np.ndarray:
        if cylinder is None:
            uv, depth = c.project(pts)
            return np.where(depth[:, None] > 0, uv, 1e3)
        return silhouette_centroids(c, pts, *cylinder)

    fixed = fovy_deg is not None
    full = lambda p: np.r_[p[:6], fovy_deg, p[6:]] if fixed else p  # noqa: E731

    def residual(p, pts, pix):
        p = full(p)
        c = _camera_of(p, size)
        res = (predict(c, pts) - pix).ravel()
        if table is not None:
            res = np.concatenate([res, table_residuals(c, p[7:10], table[0], table[1])])
        return res

    if fixed:
        cam = Camera(cam.pos, cam.rot, float(fovy_deg), size)
    p0 = _camera_params(cam)
    if table is not None:
        p0 = np.r_[p0, initial_table(cam, *table)]
    if fixed:
        p0 = np.r_[p0[:6], p0[7:]]
    keep = np.ones(len(points), bool)
    for _ in range(2):
        fit = scipy.optimize.least_squares(
            residual, p0, args=(points[keep], pixels[keep]), loss="soft_l1", f_scale=1.0
        )
        p0 = fit.x
        err = np.linalg.norm((predict(_camera_of(full(p0), size), points) - pixels), axis=1)
        keep = err < outlier_px
    p0 = full(p0)
    table_err = (
        np.abs(table_residuals(_camera_of(p0, size), p0[7:10], *table)) if table else np.zeros(0)
    )
    return CameraFit(_camera_of(p0, size), err, keep, p0[7:10].copy() if table else None, table_err)


# ---------------------------------------------------------------------------------- object size


def _cylinder_rims(radius: float, half_height: float, n: int) -> np.ndarray:
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)], 1)
    return np.concatenate([ring + [0, 0, half_height], ring - [0, 0, half_height]])


def _hulls(cam: Camera, centres: np.ndarray, radius: float, half_height: float, n: int):
    """Projected silhouette polygons (convex hulls, [K_i, 2] each; None if behind the camera)."""
    from scipy.spatial import ConvexHull  # noqa: PLC0415

    rims = _cylinder_rims(radius, half_height, n)
    uv, depth = cam.project((np.asarray(centres, np.float64)[:, None] + rims).reshape(-1, 3))
    uv, depth = uv.reshape(len(centres), -1, 2), depth.reshape(len(centres), -1)
    return [
        None if np.any(d <= 0) else u[ConvexHull(u).vertices]
        for u, d in zip(uv, depth, strict=True)
    ]


def polygon_moments(poly: np.ndarray) -> np.ndarray:
    """[area, centroid x, centroid y, var x, var y] of a simple polygon [K, 2] (pixels)."""
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2
    cx = ((x + xn) * cross).sum() / (6 * area)
    cy = ((y + yn) * cross).sum() / (6 * area)
    ixx = ((x * x + x * xn + xn * xn) * cross).sum() / (12 * area)
    iyy = ((y * y + y * yn + yn * yn) * cross).sum() / (12 * area)
    return np.array([abs(area), cx, cy, ixx - cx * cx, iyy - cy * cy])


def mask_moments(masks: np.ndarray) -> np.ndarray:
    """[N, 5] (area, centroid x, centroid y, var x, var y) of bool masks [N, S, S], in the
    continuous pixel coordinates (a pixel is a unit square: its own variance 1/12 included)."""
    (cx, cy), area = mask_centroids(masks)[0].T, masks.sum(axis=(1, 2)).astype(float)
    rows, cols = np.mgrid[: masks.shape[1], : masks.shape[2]] + 0.5
    n = np.maximum(area, 1)
    vx = (masks * cols**2).sum(axis=(1, 2)) / n - cx**2 + 1 / 12
    vy = (masks * rows**2).sum(axis=(1, 2)) / n - cy**2 + 1 / 12
    return np.stack([area, cx, cy, vx, vy], 1)


def silhouette_moments(
    cam: Camera, centres: np.ndarray, radius: float, half_height: float, n: int = 32
) -> np.ndarray:
    """[N, 5] moments (see polygon_moments) of the silhouettes of upright cylinders at
    base-frame centres [N, 3]; rows behind the camera are 1e3."""
    out = np.full((len(centres), 5), 1e3)
    for i, hull in enumerate(_hulls(cam, centres, radius, half_height, n)):
        if hull is not None:
            out[i] = polygon_moments(hull)
    return out


def silhouette_centroids(
    cam: Camera, centres: np.ndarray, radius: float, half_height: float, n: int = 32
) -> np.ndarray:
    """Pixel centroids [N, 2] of the silhouettes of upright cylinders at base-frame centres."""
    return silhouette_moments(cam, centres, radius, half_height, n)[:, 1:3]


def fit_object_size(
    cam: Camera, centres: np.ndarray, masks: np.ndarray
) -> tuple[float, float, dict[str, float]]:
    """(radius, half height, stats) of the upright cylinder whose silhouettes match `masks`
    [N, S, S] (published masks of a fully visible object at base-frame centres [N, 3]).

    Least squares on the per-frame log ratios of area and of the horizontal and vertical
    spreads (square roots of the variances), model over published.
    """
    pub = mask_moments(masks)

    def stats(m):
        return np.log(np.stack([m[:, 0], np.sqrt(m[:, 3]), np.sqrt(m[:, 4])], 1))

    target = stats(pub)

    def residual(p):
        return (stats(silhouette_moments(cam, centres, p[0], p[1])) - target).ravel()

    fit = scipy.optimize.least_squares(residual, [0.035, 0.035], bounds=([0.005] * 2, [0.2] * 2))
    model = silhouette_moments(cam, centres, *fit.x)
    ratio = np.exp(np.median(stats(model) - target, axis=0))
    out = {
        "frames": len(centres),
        "area_px": float(np.median(pub[:, 0])),
        "model_area_px": float(np.median(model[:, 0])),
        "area_ratio": float(ratio[0]),
        "width_ratio": float(ratio[1]),
        "height_ratio": float(ratio[2]),
    }
    return float(fit.x[0]), float(fit.x[1]), out


# ---------------------------------------------------------------------------------- table


def cast_to_plane(cam: Camera, pixels: np.ndarray, z: float) -> np.ndarray:
    """Base-frame points [N, 3] where the rays through pixels [N, 2] meet the plane at height z."""
    rays = cam.ray(pixels)
    t = (z - cam.pos[2]) / rays[:, 2]
    return cam.pos + t[:, None] * rays


def table_near(cam: Camera, table_z: float, mask: np.ndarray) -> float:
    """Base-frame x of the table's near edge: the bottom boundary of the lowest row of the bool
    [S, S] table mask holding S/8 table pixels, cast onto the table plane (median over its
    columns). If that row is the image's last, the edge is out of view: the bottom boundary
    then gives an upper bound, returned as it is."""
    rows = np.flatnonzero(mask.sum(1) > mask.shape[1] // 8)
    if rows.size == 0:
        raise ValueError("no table pixels: cannot place the table's near edge")
    bottom = rows[-1]
    cols = np.flatnonzero(mask[bottom])
    pixels = np.stack([cols + 0.5, np.full(cols.size, bottom + 1.0)], 1)
    return float(np.median(cast_to_plane(cam, pixels, table_z)[:, 0]))


def table_borders(mask: np.ndarray) -> dict[str, np.ndarray]:
    """Pixels [K, 2] (column, row; pixel centres) on the left, right and far borders of the
    table in a bool [S, S] mask whose rows each hold one run of table pixels."""
    rows = np.flatnonzero(mask.sum(1) > mask.shape[1] // 8)
    if rows.size == 0:
        return {"left": np.zeros((0, 2)), "right": np.zeros((0, 2)), "far": np.zeros((0, 2))}
    left = np.array([[np.argmax(mask[r]), r + 0.5] for r in rows])
    right = np.array([[mask.shape[1] - np.argmax(mask[r, ::-1]), r + 0.5] for r in rows])
    top = rows[0]
    cols = np.flatnonzero(mask[top + 1])
    far = np.stack([cols + 0.5, np.full(cols.size, float(top))], 1)
    return {"left": left, "right": right, "far": far}
