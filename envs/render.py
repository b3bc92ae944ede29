"""Off-screen rendering of recorded MuJoCo states: qpos [T, nq] -> uint8 frames [T, H, W, 3].

The OpenGL backend is fixed when `mujoco` is first imported (it reads ``MUJOCO_GL``), so this
module chooses one before its own ``import mujoco``: an explicit ``MUJOCO_GL`` is respected,
otherwise EGL is probed, then OSMesa, each in a short subprocess (a failed GL init can abort a
process). Entry points that render should import this module (or call `select_gl_backend`)
before anything else imports mujoco.

`RenderSettings` overrides the shadow map size and multisampling (``offsamples``) on a private
copy of the model (None keeps the model's own); tessellation is the scene's (<visual> is the
world's). What each setting costs, measured: docs/results/rendering_cost.md.

Parallelism: `RenderPool` runs worker processes each with its own GL context. llvmpipe
rasterises on several threads but transforms vertices on one, so on 2 cores two workers
render more frames/s than one process (docs/results/rendering_cost.md,
benchmarks/collect_speed.py).
"""

from __future__ import annotations

import copy
import dataclasses
import multiprocessing
import os
import subprocess
import sys
from collections.abc import Callable, Sequence

import numpy as np

GL_BACKENDS = ("egl", "osmesa")
_PROBE = "import mujoco; c = mujoco.GLContext(8, 8); c.make_current(); c.free()"


def _probe_backend(backend: str) -> bool:
    """True if a fresh process with MUJOCO_GL=backend can make an OpenGL context current."""
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        result = subprocess.run(
            [sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=60
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return result.returncode == 0


def _imported_backend() -> str | None:
    """The backend the already-imported mujoco uses ('' = its default), or None if not imported."""
    if "mujoco" not in sys.modules:
        return None
    from mujoco.rendering.classic import gl_context  # noqa: PLC0415 (mujoco already imported)

    return getattr(gl_context, "_MUJOCO_GL", "")


def choose_gl_backend(
    requested: str, candidates: Sequence[str], probe: Callable[[str], bool]
) -> str:
    """`requested` if set, else the first of `candidates` for which probe(backend) is True.

    Raises:
      RuntimeError: nothing requested and no candidate works.
    """
    requested = requested.strip().lower()
    if requested:
        return requested
    for backend in candidates:
        if probe(backend):
            return backend
    raise RuntimeError(
        f"No off-screen OpenGL backend works (tried MUJOCO_GL={list(candidates)}). EGL needs "
        "libEGL + Mesa (apt-get install libegl1 libgl1-mesa-dri); OSMesa needs libOSMesa "
        "(apt-get install libosmesa6)."
    )


def select_gl_backend(
    candidates: Sequence[str] = GL_BACKENDS, probe: Callable[[str], bool] = _probe_backend
) -> str:
    """Sets ``MUJOCO_GL`` to the chosen backend (see `choose_gl_backend`) and returns it.

    An explicit ``MUJOCO_GL`` is respected (failures then surface when a renderer is created).
    If mujoco is already imported the backend cannot change: returns the one in use.
    """
    imported = _imported_backend()
    if imported is not None:
        return imported
    backend = choose_gl_backend(os.environ.get("MUJOCO_GL", ""), candidates, probe)
    os.environ["MUJOCO_GL"] = backend
    return backend


_GL_HELP = (
    "Set MUJOCO_GL=egl (Mesa EGL) or MUJOCO_GL=osmesa (apt-get install libosmesa6) before mujoco "
    "is imported, or leave it unset to auto-select."
)
select_gl_backend()
try:
    import mujoco  # noqa: E402 (must follow the backend choice)
except (ImportError, AttributeError, OSError) as _err:  # a GL library missing for MUJOCO_GL
    raise RuntimeError(
        f"Cannot create an off-screen OpenGL renderer with MUJOCO_GL={os.environ['MUJOCO_GL']}: "
        f"importing mujoco failed ({type(_err).__name__}: {_err}). {_GL_HELP}"
    ) from _err


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """Image size and quality. None keeps the model's own ``<visual><quality>`` value.

    shadow_size: shadow map side in texels (0 disables shadows); cost ~ shadow_size^2.
    multisamples: MSAA samples of the off-screen buffer (0 disables anti-aliasing).
    """

    height: int = 128
    width: int = 128
    shadow_size: int | None = None
    multisamples: int | None = None

    def __post_init__(self):
        if self.height <= 0 or self.width <= 0:
            raise ValueError(f"image size must be positive, got {self.height}x{self.width}")
        for name in ("shadow_size", "multisamples"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name} must be >= 0 or None, got {value}")


def _render_model(model: mujoco.MjModel, settings: RenderSettings) -> mujoco.MjModel:
    """A copy of `model` whose visual settings fit `settings` (the caller's model is untouched)."""
    model = copy.copy(model)
    vis = model.vis
    vis.global_.offwidth = max(vis.global_.offwidth, settings.width)
    vis.global_.offheight = max(vis.global_.offheight, settings.height)
    if settings.shadow_size is not None:
        vis.quality.shadowsize = settings.shadow_size
    if settings.multisamples is not None:
        vis.quality.offsamples = settings.multisamples
    return model


def camera_id(model: mujoco.MjModel, camera: str | int) -> int:
    """Id of a named (or numbered) camera, with a clear error listing the model's cameras."""
    names = [model.camera(i).name for i in range(model.ncam)]
    if isinstance(camera, str):
        if camera not in names:
            raise ValueError(f"camera {camera!r} not in model; cameras: {names}")
        return names.index(camera)
    if not 0 <= camera < model.ncam:
        raise ValueError(f"camera id {camera} out of range; model has {model.ncam} cameras")
    return int(camera)


def _check_qpos(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must be [T, nq={model.nq}], got shape {qpos.shape}")
    if not np.all(np.isfinite(qpos)):
        raise ValueError("qpos contains non-finite values")
    return qpos


def set_state(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    qpos: np.ndarray,
    mocap_pos: np.ndarray | None = None,
    mocap_quat: np.ndarray | None = None,
) -> None:
    """Puts one recorded state into `data` and computes what rendering reads (poses, cameras).

    qpos [nq]; mocap_pos [nmocap, 3]; mocap_quat [nmocap, 4]. Only kinematics: no contacts or
    dynamics are needed to draw a recorded state.
    """
    data.qpos[:] = qpos
    if mocap_pos is not None:
        data.mocap_pos[:] = mocap_pos
    if mocap_quat is not None:
        data.mocap_quat[:] = mocap_quat
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)  # subtree COMs for tracking cameras/lights
    mujoco.mj_camlight(model, data)


class StateRenderer:
    """Renders recorded states of one model from one camera; owns a GL context (close it).

    Usage: ``with StateRenderer(model, 'robot_view', RenderSettings(64, 64)) as r:
    frames = r.render(qpos)``.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str | int | mujoco.MjvCamera,
        settings: RenderSettings = RenderSettings(),
    ):
        self.camera = camera if isinstance(camera, mujoco.MjvCamera) else camera_id(model, camera)
        self.settings = settings
        self.model = _render_model(model, settings)
        self.data = mujoco.MjData(self.model)
        try:
            self._renderer = mujoco.Renderer(self.model, settings.height, settings.width)
        except Exception as err:  # GL init failures come as several exception types
            backend = os.environ.get("MUJOCO_GL", "<unset>")
            raise RuntimeError(
                f"Cannot create an off-screen OpenGL renderer with MUJOCO_GL={backend}: {err}. "
                + _GL_HELP
            ) from err

    def render(
        self,
        qpos: np.ndarray,
        mocap_pos: np.ndarray | None = None,
        mocap_quat: np.ndarray | None = None,
        camera: str | int | mujoco.MjvCamera | None = None,
    ) -> np.ndarray:
        """qpos [T, nq], mocap_* [T, nmocap, 3|4] -> uint8 frames [T, H, W, 3]."""
        qpos = _check_qpos(self.model, qpos)
        cam = self.camera if camera is None else camera
        if isinstance(cam, str | int) and not isinstance(cam, mujoco.MjvCamera):
            cam = camera_id(self.model, cam)
        frames = np.empty((len(qpos), self.settings.height, self.settings.width, 3), np.uint8)
        for t in range(len(qpos)):
            set_state(
                self.model,
                self.data,
                qpos[t],
                None if mocap_pos is None else mocap_pos[t],
                None if mocap_quat is None else mocap_quat[t],
            )
            self._renderer.update_scene(self.data, camera=cam)
            self._renderer.render(out=frames[t])
        return frames

    def segmentation(self, qpos: np.ndarray) -> np.ndarray:
        """qpos [nq] -> int32 [H, W, 2] (object id, object type) per pixel; -1 = background."""
        set_state(self.model, self.data, _check_qpos(self.model, qpos[None])[0])
        self._renderer.enable_segmentation_rendering()
        try:
            self._renderer.update_scene(self.data, camera=self.camera)
            return self._renderer.render().copy()
        finally:
            self._renderer.disable_segmentation_rendering()

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> StateRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def render_states(
    model: mujoco.MjModel,
    camera: str | int,
    qpos: np.ndarray,
    settings: RenderSettings = RenderSettings(),
) -> np.ndarray:
    """One-shot: qpos [T, nq] -> uint8 [T, H, W, 3] (creates and frees a GL context)."""
    with StateRenderer(model, camera, settings) as renderer:
        return renderer.render(qpos)


# ---------------------------------------------------------------- worker pool over episodes

_worker_renderer: StateRenderer | None = None


def _worker_init(model: mujoco.MjModel, camera: str | int, settings: RenderSettings) -> None:
    global _worker_renderer  # one renderer per worker process, made once
    _worker_renderer = StateRenderer(model, camera, settings)


def _worker_render(qpos: np.ndarray) -> np.ndarray:
    assert _worker_renderer is not None
    return _worker_renderer.render(qpos)


class RenderPool:
    """Renders many episodes, serially (workers=0) or in worker processes each with its own GL
    context. Workers are spawned (not forked): forking a process that holds a GL context or
    JAX's threads is unsafe.

    ``with RenderPool(model, camera, settings, workers=2) as pool:
    frames = pool.render([qpos_0, qpos_1, ...])`` -> list of uint8 [T_i, H, W, 3].
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str | int,
        settings: RenderSettings = RenderSettings(),
        workers: int = 0,
    ):
        if workers < 0:
            raise ValueError(f"workers must be >= 0, got {workers}")
        camera_id(model, camera)  # fail here, not in a worker
        self.workers = workers
        self._serial = StateRenderer(model, camera, settings) if workers == 0 else None
        self._pool = None
        if workers > 0:
            ctx = multiprocessing.get_context("spawn")
            self._pool = ctx.Pool(workers, _worker_init, (model, camera, settings))

    def render(self, episodes: Sequence[np.ndarray]) -> list[np.ndarray]:
        """episodes: list of qpos [T_i, nq] -> list of uint8 [T_i, H, W, 3] in the same order."""
        if self._serial is not None:
            return [self._serial.render(q) for q in episodes]
        return self._pool.map(_worker_render, [np.asarray(q) for q in episodes], chunksize=1)

    def close(self) -> None:
        if self._serial is not None:
            self._serial.close()
        if self._pool is not None:
            self._pool.close()
            self._pool.join()

    def __enter__(self) -> RenderPool:
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None and exc[0] is not None:
            self._pool.terminate()
            self._pool = None
        self.close()


# ---------------------------------------------------------------- camera geometry


def camera_matrices(
    model: mujoco.MjModel, data: mujoco.MjData, camera: str | int, height: int, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pinhole model of a perspective camera in the current `data` (after set_state/mj_forward).

    Returns (K [3, 3] intrinsics in pixels, R [3, 3] camera-to-world rotation, p [3] camera
    position). MuJoCo cameras look along their -z axis with +y up; fovy is the vertical field
    of view and pixels are square.
    """
    cam = camera_id(model, camera)
    if model.cam_projection[cam] != mujoco.mjtProjection.mjPROJ_PERSPECTIVE:
        raise ValueError(f"camera {camera!r} is not a perspective camera")
    if np.any(model.cam_sensorsize[cam] > 0):
        raise ValueError(f"camera {camera!r} uses sensorsize/focal intrinsics, not fovy")
    f = 0.5 * height / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
    K = np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    R = data.cam_xmat[cam].reshape(3, 3).copy()
    return K, R, data.cam_xpos[cam].copy()


def project_points(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    camera: str | int,
    points: np.ndarray,
    height: int,
    width: int,
) -> tuple[np.ndarray, np.ndarray]:
    """World points [N, 3] -> (pixels [N, 2] as (column, row) from the top-left, depth [N])."""
    K, R, p = camera_matrices(model, data, camera, height, width)
    local = (np.asarray(points, np.float64) - p) @ R  # world -> camera frame
    depth = -local[:, 2]
    x, y = local[:, 0] / depth, local[:, 1] / depth
    col = K[0, 2] + K[0, 0] * x
    row = K[1, 2] - K[1, 1] * y  # image rows grow downwards, camera +y is up
    return np.stack([col, row], axis=1), depth
