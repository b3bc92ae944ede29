"""Dataset collection: input checks, a tiny collection, resume, determinism, overwrite.

Physics runs in C MuJoCo here: an MJX compile of the full scene takes minutes on a 2-core CPU.
The MJX branch's batching (padding to one compiled batch size) is checked with rollout_mjx
replaced by the C rollout; MJX itself is tested with the physics (tests of envs/rollout.py).
"""

import json
import pathlib

import numpy as np
import pytest
from PIL import Image

from envs import collect  # isort: skip (picks the GL backend before mujoco is imported)
from dmbn_jax.data import IncompleteDatasetError, load_dataset, reference_paths  # noqa: I001
from experiments.configs.collect import get_config

N = 4
SIZE = 64


def tiny_config(**overrides):
    c = get_config()
    c.num_episodes, c.image_size, c.physics, c.batch_size = N, SIZE, "c", 3
    c.render_workers, c.contact_sheet = 0, False
    c.update(overrides)
    return c


def records(workdir: pathlib.Path) -> list:
    """Per-episode records (file checksums, info, theta, action) from the metadata."""
    meta = json.loads((workdir / "dataset" / "metadata.json").read_text())
    return [(e["action"], e["theta"], e["info"], e["files"]) for e in meta["episodes"]]


def episode_bytes(workdir: pathlib.Path, i: int) -> dict[str, bytes]:
    d = workdir / "dataset" / "episodes" / f"{i:06d}"
    return {p.name: p.read_bytes() for p in sorted(d.glob("*.npy"))}


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """A straight 4-episode collection (with the contact sheet), shared by the tests."""
    workdir = tmp_path_factory.mktemp("straight") / "run"
    summary = collect.collect_dataset(tiny_config(contact_sheet=True), workdir, progress=False)
    return workdir, summary


# ---------------------------------------------------------------- bad input, before any work


@pytest.mark.parametrize("size", [64, 128, 192, 1024])
def test_image_size_rule_accepts_multiples_of_64(size):
    assert collect.check_image_size(size) == size


@pytest.mark.parametrize("size", [0, -64, 32, 100, 130, 128.0, True, "128"])
def test_image_size_rule_rejects_others(size):
    with pytest.raises(ValueError, match="image size"):
        collect.check_image_size(size)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"variant": "mars"}, "unknown variant 'mars'"),
        ({"scene": {"other_kind": "ghost"}}, "other_kind"),
        ({"object_spread": 0.5}, "object_spread"),
        ({"actions": ("push", "throw")}, "unknown action 'throw'"),
        ({"actions": ()}, "actions is empty"),
        ({"num_episodes": 0}, "num_episodes must be an integer >= 1"),
        ({"num_episodes": -3}, "num_episodes must be an integer >= 1"),
        ({"image_size": 100}, "not a positive multiple of 64"),
        ({"agent": "other"}, "has no other agent"),
        ({"variant": "other_across"}, "our robot waits there"),
        ({"agent": "robot"}, "unknown agent"),
        ({"physics": "bullet"}, "unknown physics"),
        ({"batch_size": 0}, "batch_size"),
        ({"render_workers": -1}, "render_workers"),
        ({"success_tolerance": 0.0}, "success_tolerance"),
        ({"splits": {"train": 0.5, "test": 0.2}}, "must sum to 1"),
    ],
)
def test_bad_config_rejected_before_any_work(tmp_path, overrides, message):
    workdir = tmp_path / "run"
    with pytest.raises(ValueError, match=message):
        collect.collect_dataset(tiny_config(**overrides), workdir, progress=False)
    assert not workdir.exists()


def test_existing_workdir_refused_without_flag(tmp_path):
    workdir = tmp_path / "run"
    workdir.mkdir()
    (workdir / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="--resume .* --overwrite"):
        collect.collect_dataset(tiny_config(), workdir, progress=False)
    assert [p.name for p in workdir.iterdir()] == ["keep.txt"]
    with pytest.raises(ValueError, match="not both"):
        collect.collect_dataset(tiny_config(), workdir, resume=True, overwrite=True)


def test_episode_success_needs_the_target_effect_and_nothing_else():
    ok = collect.episode_success
    assert ok("push", {"push_distance": 0.28, "lift_height": 0.0}, 0.1)
    assert not ok("push", {"push_distance": 0.05, "lift_height": 0.0}, 0.1)  # barely moved
    assert not ok("push", {"push_distance": 3.0, "lift_height": 0.0}, 0.1)  # flung away
    assert not ok("push", {"push_distance": 0.3, "lift_height": -0.5}, 0.1)  # fell off
    assert ok("grasp", {"push_distance": 0.01, "lift_height": 0.29}, 0.1)
    assert not ok("grasp", {"push_distance": 0.01, "lift_height": 0.0}, 0.1)  # not lifted
    assert not ok("grasp", {"push_distance": 0.5, "lift_height": 0.3}, 0.1)  # dragged away


# ---------------------------------------------------------------- a tiny collection


def test_tiny_collection_is_a_valid_dataset(straight):
    workdir, summary = straight
    ds = load_dataset(workdir / "dataset")  # validates shapes, dtypes, checksums
    assert ds.num_episodes == N
    assert ds.actions == ["push", "grasp", "push", "grasp"]
    assert ds.modalities["image"] == {"shape": [SIZE, SIZE, 3], "dtype": "uint8"}
    assert ds.modalities["joint"] == {"shape": [7], "dtype": "float32"}
    for name in ("object_pos", "ee_pose", "qpos"):
        assert name in ds.modalities
    assert sorted(np.concatenate([ds.split_indices(s) for s in ds.splits]).tolist()) == [0, 1, 2, 3]
    assert ds.metadata["scene"]["variant"] == "default"
    assert ds.metadata["scene"]["physics"] == "c"
    ep = ds.episode(1)
    assert ep.arrays["image"].shape[0] == ep.arrays["joint"].shape[0] == ds.lengths[1]
    assert ep.arrays["image"].std() > 10
    op = ep.arrays["object_pos"]
    assert ep.info["push_distance"] == pytest.approx(np.linalg.norm(op[-1, :2] - op[0, :2]))
    assert ep.info["lift_height"] == pytest.approx(float(op[-1, 2]) - float(op[0, 2]))
    # thetas follow the per-episode seeding rule; lengths follow the plans
    plan = collect.episode_plan(0, N, ("push", "grasp"))
    np.testing.assert_allclose(ds.thetas, plan.thetas)
    assert len(set(ds.lengths.tolist())) > 1  # episodes differ in length, as published ones do
    assert ep.info["moved_step"] > 0 and 0 <= ep.info["object_hidden_frames"] < ds.lengths[1]


def test_summary_table_and_contact_sheet(straight):
    workdir, summary = straight
    on_disk = json.loads((workdir / "summary.json").read_text())
    assert on_disk["episodes"] == N and on_disk["per_action"]["push"]["episodes"] == 2
    assert sum(sum(c.values()) for c in summary["splits"].values()) == N
    push = on_disk["per_action"]["push"]
    assert 0 <= push["object_hidden_fraction"] <= 1 and push["object_pixels_median"] > 0
    table = collect.format_collection(summary)
    assert "push" in table and "grasp" in table and "train" in table and "hidden" in table
    # 2 episodes x 4 views, 6 frames each; with the published data also published vs ours
    rows = 8 + 4 * (reference_paths.reference_found())
    with Image.open(workdir / "contact_sheet.png") as img:
        assert img.width > 6 * 128 and rows * 128 < img.height < (rows + 1) * 130
        assert np.asarray(img).std() > 10


def test_scene_numbers_come_from_the_config(tmp_path):
    """A scene nobody named (an object of another colour and size) is a config override."""
    config = tiny_config(num_episodes=1)
    config.scene.object_rgba = (0.9, 0.1, 0.1, 1.0)
    config.scene.object_size_scale = 1.2
    scene = collect.scene_of(config)
    assert scene.object_rgba == (0.9, 0.1, 0.1, 1.0) and scene.object_size_scale == 1.2
    assert collect.scene_of(tiny_config()).object_rgba != scene.object_rgba
    workdir = tmp_path / "run"
    collect.collect_dataset(config, workdir, progress=False)
    ds = load_dataset(workdir / "dataset")
    assert ds.metadata["scene"]["scene_config"]["object_rgba"] == [0.9, 0.1, 0.1, 1.0]
    img = ds.episode(0).arrays["image"][-1].astype(int)
    assert ((img[..., 0] > 120) & (img[..., 1] < 60)).sum() > 10  # red object pixels


# ---------------------------------------------------------------- resume and determinism


class Interrupt(Exception):
    pass


def test_resume_after_interruption_equals_straight_run(tmp_path, straight):
    """Interrupted after 2 episodes (mid physics batch), then resumed to 4."""
    workdir = tmp_path / "run"

    def stop_after_two(i, episode):
        if i == 1:
            raise Interrupt

    with pytest.raises(Interrupt):
        collect.collect_dataset(tiny_config(), workdir, progress=False, callback=stop_after_two)
    with pytest.raises(IncompleteDatasetError):
        load_dataset(workdir / "dataset")
    first = [episode_bytes(workdir, i) for i in range(2)]
    summary = collect.collect_dataset(tiny_config(), workdir, resume=True, progress=False)
    assert summary["new_episodes"] == 2
    assert [episode_bytes(workdir, i) for i in range(2)] == first  # kept bit-identical
    assert records(workdir) == records(straight[0])
    for i in range(N):
        assert episode_bytes(workdir, i) == episode_bytes(straight[0], i)
    assert load_dataset(workdir / "dataset").splits == load_dataset(straight[0] / "dataset").splits


def test_resume_extends_a_finished_dataset(tmp_path, straight):
    workdir = tmp_path / "run"
    collect.collect_dataset(tiny_config(num_episodes=2), workdir, progress=False)
    collect.collect_dataset(tiny_config(), workdir, resume=True, progress=False)
    assert records(workdir) == records(straight[0])
    with pytest.raises(ValueError, match="already has 4 episodes"):
        collect.collect_dataset(tiny_config(num_episodes=3), workdir, resume=True)


def test_resume_with_other_settings_refused(tmp_path):
    workdir = tmp_path / "run"
    collect.collect_dataset(tiny_config(num_episodes=1), workdir, progress=False)
    with pytest.raises(ValueError, match="cannot resume"):
        collect.collect_dataset(tiny_config(image_size=128), workdir, resume=True)
    with pytest.raises(ValueError, match="cannot resume"):
        collect.collect_dataset(tiny_config(seed=5), workdir, resume=True)


def test_same_seed_same_dataset_with_or_without_workers(tmp_path, straight):
    workdir = tmp_path / "run"
    collect.collect_dataset(tiny_config(render_workers=2), workdir, progress=False)
    assert records(workdir) == records(straight[0])
    other = tmp_path / "other_seed"
    collect.collect_dataset(tiny_config(num_episodes=2, seed=1), other, progress=False)
    assert [r[1] for r in records(other)] != [r[1] for r in records(straight[0])[:2]]


def test_overwrite_replaces(tmp_path):
    workdir = tmp_path / "run"
    collect.collect_dataset(tiny_config(num_episodes=2), workdir, progress=False)
    collect.collect_dataset(
        tiny_config(num_episodes=1, seed=3), workdir, overwrite=True, progress=False
    )
    ds = load_dataset(workdir / "dataset")
    assert ds.num_episodes == 1 and ds.metadata["seed"] == 3


def test_mjx_branch_pads_batches_to_one_shape(tmp_path, monkeypatch, straight):
    """Every MJX call gets batch_size episodes (one compiled shape); padding is dropped."""
    from envs import rollout

    sizes = []

    def fake_mjx(model, info, specs):
        sizes.append(len(specs))
        return rollout.rollout_c(model, info, specs)

    monkeypatch.setattr(collect, "rollout_mjx", fake_mjx)
    workdir = tmp_path / "run"
    summary = collect.collect_dataset(tiny_config(physics="mjx"), workdir, progress=False)
    assert sizes == [3, 3] and summary["physics"] == "mjx"
    ours = [(a, t, i) for a, t, i, _ in records(workdir)]
    assert ours == [(a, t, i) for a, t, i, _ in records(straight[0])]


def test_other_agent_collection_records_its_joints(tmp_path):
    """In an other_* variant the other robot acts; our arm holds still."""
    workdir = tmp_path / "run"
    config = tiny_config(num_episodes=1, variant="other_left", agent="other")
    collect.collect_dataset(config, workdir, progress=False)
    ds = load_dataset(workdir / "dataset")
    ep = ds.episode(0)
    assert ds.metadata["scene"]["agent"] == "other" and ep.info["agent"] == "other"
    assert ds.modalities["other_joint"]["shape"] == [7]
    assert np.ptp(ep.arrays["other_joint"][:, :6], axis=0).max() > 0.1  # the other arm moves
    assert np.ptp(ep.arrays["joint"][:, :6], axis=0).max() < 0.05  # ours holds its pose
    assert ep.info["min_agent_distance"] > 0  # the two robots never touch


def test_joint_source_reference_stores_the_servo_references(tmp_path, straight):
    """joint_source='reference': the 'joint' modality is the references (the mirror models
    imagine what they execute); the default stays the measured angles."""
    config = tiny_config(num_episodes=1, joint_source="reference")
    collect.collect_dataset(config, tmp_path / "run", progress=False)
    ep = load_dataset(tmp_path / "run" / "dataset").episode(0)
    np.testing.assert_array_equal(ep.arrays["joint"], ep.arrays["joint_ref"])
    measured = load_dataset(straight[0] / "dataset").episode(0)
    assert np.abs(measured.arrays["joint"] - measured.arrays["joint_ref"]).max() > 1e-3
    with pytest.raises(ValueError, match="joint_source"):
        collect.validate_config(tiny_config(joint_source="commanded"))
