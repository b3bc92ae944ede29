"""Off-screen rendering: backend choice, geometry of the frames, variants, worker pool."""

import copy
import os
import subprocess
import sys

import numpy as np
import pytest

from envs import render  # isort: skip (picks the GL backend before mujoco is imported)
import mujoco  # noqa: I001

from envs import calibration
from envs.rollout import plan_episodes, rollout_c
from envs.scene import VARIANTS, build_scene, scene_config

SIZE = 64
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def scene():
    return build_scene(scene_config("default", image_size=SIZE))


@pytest.fixture(scope="module")
def episodes(scene):
    """qpos [T, nq] of one push and one grasp along the same direction (C MuJoCo: fast)."""
    model, info = scene
    specs = plan_episodes(model, info, ["push", "grasp"], np.array([0.5, 0.5]))
    traj = rollout_c(model, info, specs)
    n = traj["length"]
    return {"push": traj["qpos"][0, : n[0]], "grasp": traj["qpos"][1, : n[1]]}


@pytest.fixture(scope="module")
def frames(scene, episodes):
    model, info = scene
    with render.StateRenderer(model, info.camera, render.RenderSettings(SIZE, SIZE)) as r:
        return {k: r.render(q) for k, q in episodes.items()}


def _yellow(img: np.ndarray) -> np.ndarray:
    """bool [H, W]: the object's yellow under any lighting."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 60) & (g > 0.6 * r) & (b < 0.45 * g)


def _dilate(mask: np.ndarray) -> np.ndarray:
    """bool [H, W] grown by one pixel (8-neighbourhood)."""
    padded = np.pad(mask, 1)
    h, w = mask.shape
    return np.any([padded[i : i + h, j : j + w] for i in range(3) for j in range(3)], axis=0)


def _arm_geoms(model: mujoco.MjModel, prefix: str = "self_") -> np.ndarray:
    return np.array(
        [g for g in range(model.ngeom) if model.body(model.geom_bodyid[g]).name.startswith(prefix)]
    )


def _state(model, qpos):
    data = mujoco.MjData(model)
    render.set_state(model, data, qpos)
    return data


# ---------------------------------------------------------------- backend


def test_choose_backend_respects_request_then_probes_in_order():
    probed = []
    probe = lambda b: probed.append(b) or b == "osmesa"
    assert render.choose_gl_backend(" EGL ", ("egl", "osmesa"), probe) == "egl"
    assert probed == []  # an explicit choice is not probed
    assert render.choose_gl_backend("", ("egl", "osmesa"), probe) == "osmesa"
    assert probed == ["egl", "osmesa"]


def test_choose_backend_clear_error_when_none_works():
    with pytest.raises(RuntimeError, match="No off-screen OpenGL backend works.*egl.*osmesa"):
        render.choose_gl_backend("", ("egl", "osmesa"), lambda b: False)


def test_auto_selection_in_fresh_process_renders():
    """Without MUJOCO_GL a fresh process picks a working backend and renders a frame."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    code = (
        "from envs import render; import mujoco, numpy as np, os;"
        'm = mujoco.MjModel.from_xml_string(\'<mujoco><worldbody><light pos="0 0 1"/>'
        '<geom type="box" size=".1 .1 .1"/><camera name="c" pos="0 0 1"/></worldbody></mujoco>\');'
        "f = render.render_states(m, 'c', m.qpos0[None], render.RenderSettings(16, 16));"
        "print(os.environ['MUJOCO_GL'], f.shape, int(f.max()))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    backend, *rest = out.stdout.split()
    assert backend in render.GL_BACKENDS
    assert " ".join(rest).startswith("(1, 16, 16, 3)") and int(rest[-1]) > 0


def test_broken_backend_gives_clear_error_or_renders():
    """MUJOCO_GL=osmesa: renders where libOSMesa exists, else a RuntimeError naming the fix."""
    env = dict(os.environ, MUJOCO_GL="osmesa")
    env.pop("PYOPENGL_PLATFORM", None)
    code = (
        "from envs import render; import mujoco;"
        'm = mujoco.MjModel.from_xml_string(\'<mujoco><worldbody><camera name="c"/>'
        "</worldbody></mujoco>');"
        "print(render.render_states(m, 'c', m.qpos0[None], render.RenderSettings(8, 8)).shape)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=REPO, capture_output=True, text=True, timeout=120
    )
    if out.returncode == 0:
        assert "(1, 8, 8, 3)" in out.stdout
    else:
        assert (
            "RuntimeError: Cannot create an off-screen OpenGL renderer with MUJOCO_GL=osmesa"
            in (out.stderr)
        ), out.stderr[-2000:]


# ---------------------------------------------------------------- input checks


def test_bad_inputs_are_named(scene):
    model, info = scene
    with pytest.raises(ValueError, match="camera 'nope' not in model"):
        render.StateRenderer(model, "nope")
    with pytest.raises(ValueError, match="image size must be positive"):
        render.RenderSettings(0, 64)
    with pytest.raises(ValueError, match="shadow_size"):
        render.RenderSettings(64, 64, shadow_size=-2)
    with pytest.raises(ValueError, match=r"qpos must be \[T, nq="):
        render.render_states(model, info.camera, np.zeros((3, model.nq + 1)))
    with pytest.raises(ValueError, match="workers"):
        render.RenderPool(model, info.camera, workers=-1)


# ---------------------------------------------------------------- what the frames show


def test_frames_shape_dtype_and_not_constant(frames, episodes):
    for name, f in frames.items():
        assert f.shape == (len(episodes[name]), SIZE, SIZE, 3) and f.dtype == np.uint8
        assert np.all(f.reshape(len(f), -1).std(axis=1) > 10)  # every frame has content
        assert np.abs(f[-1].astype(int) - f[0]).max() > 100  # the scene changes over time


def test_object_pixels_where_projection_says(scene, episodes, frames):
    """The yellow pixels' centroid is where the calibration's camera model puts the object's
    silhouette (envs/calibration.py, the model fitted to the published frames), over a push.

    Rendered without the arm (so it cannot occlude the object) at 128x128; the segmentation
    confirms which pixels are the object.
    """
    model, info = scene
    size = 128
    armless = copy.copy(model)
    armless.geom_rgba[_arm_geoms(model), 3] = 0.0
    qpos = episodes["push"][::6]
    checked = 0
    with render.StateRenderer(armless, info.camera, render.RenderSettings(size, size)) as r:
        images = r.render(qpos)
        for q, img in zip(qpos, images, strict=True):
            seg = r.segmentation(q)
            is_obj = (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM) & (
                seg[..., 0] == info.object_geom_id
            )
            data = _state(model, q)
            centre = data.xpos[info.object_body_id][None]
            (pix,), (depth,) = render.project_points(model, data, info.camera, centre, size, size)
            cam_id = render.camera_id(model, info.camera)
            cam = calibration.Camera(
                data.cam_xpos[cam_id], data.cam_xmat[cam_id].reshape(3, 3),
                float(model.cam_fovy[cam_id]), size,
            )  # fmt: skip
            (silhouette,) = calibration.silhouette_centroids(
                cam, centre, info.object_radius, info.object_half_height
            )
            if depth <= 0 or not np.all((pix > 8) & (pix < size - 8)):
                continue  # out of view (thrown off the table)
            yellow = _yellow(img)
            assert is_obj.sum() >= 12
            assert (yellow & is_obj).sum() >= 0.8 * is_obj.sum()  # the object's pixels are yellow
            assert not (yellow & ~_dilate(is_obj)).any()  # nothing else is (but blended edges)
            rows, cols = np.nonzero(yellow)
            centroid = np.array([cols.mean() + 0.5, rows.mean() + 0.5])  # pixel centres
            assert np.linalg.norm(centroid - silhouette) < 0.6, (centroid, silhouette)
            assert silhouette[1] < pix[1]  # the top face shows: above the centre's image
            checked += 1
    assert checked >= 5


def test_projection_matches_mujoco_camera_frame(scene):
    """A point on the camera's optical axis projects to the image centre; up is up."""
    model, info = scene
    data = _state(model, model.qpos0)
    cam = render.camera_id(model, info.camera)
    pos, axes = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
    pts = np.stack([pos - 1.0 * axes[:, 2], pos - 1.0 * axes[:, 2] + 0.1 * axes[:, 1]])
    pix, depth = render.project_points(model, data, info.camera, pts, SIZE, SIZE)
    np.testing.assert_allclose(pix[0], [SIZE / 2, SIZE / 2], atol=1e-9)
    np.testing.assert_allclose(depth, [1.0, 1.0], atol=1e-9)
    assert pix[1, 1] < pix[0, 1] and abs(pix[1, 0] - pix[0, 0]) < 1e-9


def test_arm_is_visible(scene, episodes, frames):
    """Hiding the arm changes many pixels, including those where its TCP and links project."""
    model, info = scene
    hidden = copy.copy(model)
    hidden.geom_rgba[_arm_geoms(model), 3] = 0.0
    n = len(episodes["grasp"])
    pick = [0, n // 2, n - 1]
    qpos = episodes["grasp"][pick]
    armless = render.render_states(hidden, info.camera, qpos, render.RenderSettings(SIZE, SIZE))
    with_arm = frames["grasp"][pick]
    for t, q in enumerate(qpos):
        changed = np.abs(with_arm[t].astype(int) - armless[t]).max(axis=-1) > 30
        assert changed.sum() > 100
        data = _state(model, q)
        # points inside drawn parts: the tubes' and the wrist's collision capsules, the palm
        names = ("self_link_2_col1", "self_link_3_col1", "self_link_5_col0", "self_palm_left")
        pts = data.geom_xpos[[model.geom(n).id for n in names]]
        pix, depth = render.project_points(model, data, info.camera, pts, SIZE, SIZE)
        inside = (depth > 0) & np.all((pix >= 0) & (pix < SIZE), axis=1)
        assert inside.sum() >= 2
        cols, rows = pix[inside].astype(int).T
        # each projected point lies on (or within a pixel of) the arm
        for r, c in zip(rows, cols, strict=True):
            assert changed[max(r - 1, 0) : r + 2, max(c - 1, 0) : c + 2].any(), (t, r, c)


def test_push_and_grasp_frames_differ(frames):
    push, grasp = frames["push"].astype(int), frames["grasp"].astype(int)
    diff = lambda a, b: (np.abs(a - b).max(axis=-1) > 30).sum()  # noqa: E731
    assert diff(push[0], grasp[0]) == 0  # same start state
    assert diff(push[-1], grasp[-1]) > 50  # object pushed away vs lifted


def _blue(img: np.ndarray) -> np.ndarray:
    """bool [H, W]: the blue object's colour (0.1, 0.3, 0.9) under any lighting."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (b > 60) & (b > 1.8 * r) & (b > 1.4 * g)  # the arm's blue (.35, .65, .85) is not


@pytest.mark.parametrize("variant", VARIANTS)
def test_each_variant_renders(variant, scene):
    """Every variant renders, differs from the default where it should, and shows the object in
    its colour wherever it is not hidden behind an arm. Our arm waits in its idle pose, which
    leaves the object in view (the start pose hides it, as the published start does)."""
    model, info = build_scene(scene_config(variant, image_size=SIZE))

    def idle(m, i):
        q = i.qpos0.copy()
        q[i.agents["self"].joint_qpos_adr[:6]] = i.config.idle_pose[:6]
        return q

    settings = render.RenderSettings(SIZE, SIZE)
    with render.StateRenderer(model, info.camera, settings) as r:
        img = r.render(idle(model, info)[None])[0]
        seg = r.segmentation(idle(model, info))
    assert img.std() > 10
    base_model, base_info = scene
    base = render.render_states(
        base_model, base_info.camera, idle(base_model, base_info)[None], settings
    )[0]
    differs = (np.abs(img.astype(int) - base).max(axis=-1) > 30).sum()
    if variant == "default":
        assert differs == 0
    else:
        assert differs > 5  # another agent, colour or size is visible
    is_obj = (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM) & (seg[..., 0] == info.object_geom_id)
    colour = _blue(img) if variant == "blue_object" else _yellow(img)
    if is_obj.sum() >= 3:  # not hidden behind an arm
        assert (colour & is_obj).sum() >= 0.5 * is_obj.sum()
    if variant == "blue_object":
        assert not _yellow(img).any()


def test_settings_override_copy_only(scene):
    model, info = scene
    before = (model.vis.quality.shadowsize, model.vis.quality.offsamples)
    s = render.RenderSettings(SIZE, SIZE, shadow_size=256, multisamples=0)
    with render.StateRenderer(model, info.camera, s) as r:
        assert (r.model.vis.quality.shadowsize, r.model.vis.quality.offsamples) == (256, 0)
        img = r.render(info.qpos0[None])[0]
    assert (model.vis.quality.shadowsize, model.vis.quality.offsamples) == before
    assert img.std() > 10


def test_pool_matches_serial(scene, episodes, frames):
    model, info = scene
    eps = [episodes["push"][:20], episodes["grasp"][:30], episodes["push"][30:50]]
    with render.RenderPool(model, info.camera, render.RenderSettings(SIZE, SIZE), workers=2) as p:
        out = p.render(eps)
    assert [o.shape[0] for o in out] == [20, 30, 20]
    np.testing.assert_array_equal(out[0], frames["push"][:20])
    np.testing.assert_array_equal(out[1], frames["grasp"][:30])
    np.testing.assert_array_equal(out[2], frames["push"][30:50])
