"""Training: one step lowers the loss, a tiny model overfits, resume, config checks, NaN guard.

All runs share one tiny config (so its programs compile once per session); 16x16 model images
from a 32x32 synthetic dataset (block-averaged by 2 on load).
"""

import json

import jax
import numpy as np
import pytest
from learnable_data import write_learnable_dataset

from dmbn_jax.data import load_dataset, reference_paths
from dmbn_jax.io import chunks
from dmbn_jax.model import vector_modality_config
from dmbn_jax.training import checkpoint as ckpt_lib
from dmbn_jax.training.dmbn.sampler import packed_size, sample_batch
from dmbn_jax.training.dmbn.train_step import batch_to_model_units, make_loss_fn
from dmbn_jax.training.dmbn.trainer import build_programs, initial_state
from dmbn_jax.training.dmbn.trainer import train_and_evaluate as library_train
from dmbn_jax.training.input_pipeline import load_trajectories
from dmbn_jax.training.logging import read_jsonl
from dmbn_jax.training.loop import NonFiniteLossError
from experiments import datasets, trainers
from experiments.configs.tiny import tiny_train_config


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "synthetic"
    return write_learnable_dataset(path, num_episodes=4, image_size=32, lengths=(10, 16))


def train_and_evaluate(config, workdir):
    """The library's trainer on the dataset the config names (a directory here)."""
    return library_train(config, workdir, config.data.source)


def _config(dataset, steps=20, **train):
    config = tiny_train_config(dataset, image_size=16, steps=steps)
    for k, v in train.items():
        setattr(config.train, k, v)
    return config


def _params_equal(a, b) -> bool:
    return all(
        np.array_equal(np.asarray(x), np.asarray(y))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


@pytest.fixture(scope="module")
def full_run(dataset, tmp_path_factory):
    """An uninterrupted 20-step run (checkpoints at 10 and 20)."""
    workdir = tmp_path_factory.mktemp("full")
    return train_and_evaluate(_config(dataset), workdir)


def test_one_step_lowers_loss_on_fixed_batch(dataset):
    config = _config(dataset)
    programs = build_programs(config)
    state = initial_state(config, programs)
    data, _ = load_trajectories(load_dataset(dataset), "train", programs.specs)
    batch = sample_batch(jax.random.PRNGKey(0), jax.device_put(data), programs.sampler_cfg)
    state, before = programs.batch_step(state, batch)
    assert int(state.step) == 1
    _, after = programs.batch_step(state, batch)  # loss of the updated params, same batch
    assert float(after["loss"]) < float(before["loss"])


def test_packed_encoder_gives_the_masked_loss_and_gradient(dataset):
    """The train step encodes only the sampler's packed_size observations: same loss/grads."""
    config = _config(dataset, batch_size=7, obs_max=3)  # 7 = 2 x 3 + 1: a partial block
    programs = build_programs(config)
    cfg, specs = programs.sampler_cfg, programs.specs
    params = initial_state(config, programs).params
    data, _ = load_trajectories(load_dataset(dataset), "train", specs)
    batch = sample_batch(jax.random.PRNGKey(1), jax.device_put(data), cfg)
    assert int(np.sum(batch.obs_mask["image"])) <= packed_size(cfg) == 2 * 6 + 3 < 7 * 3
    batch = batch_to_model_units(batch, specs)
    results = []
    for max_obs in (packed_size(cfg), None):
        loss_fn = make_loss_fn(programs.model, specs, max_obs)
        results.append(jax.jit(jax.value_and_grad(loss_fn, has_aux=True))(params, batch))
    for a, b in zip(jax.tree.leaves(results[0]), jax.tree.leaves(results[1]), strict=True):
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=1e-6)


def test_tiny_model_overfits_tiny_dataset(dataset, tmp_path):
    config = _config(dataset, steps=600, eval_every=600, checkpoint_every=600, log_every=200)
    config.data.eval_split = "train"  # errors on the episodes it trains on
    result = train_and_evaluate(config, tmp_path)
    first, last = result.initial_eval_metrics, result.eval_metrics
    # Images (the mean scene and the moving square) are learnt first; the joints, weighted
    # 0.01 as in the paper, follow more slowly.
    for cond in ("all", "image", "joint"):
        assert last[f"{cond}/image_mse"] < 0.2 * first[f"{cond}/image_mse"], cond
        assert last[f"{cond}/joint_mse"] < 0.7 * first[f"{cond}/joint_mse"], cond
    assert last["loss"] < first["loss"]
    assert (tmp_path / "best").is_dir()
    records = [r for r in read_jsonl(tmp_path) if r["split"] == "train"]
    assert [r["step"] for r in records] == [200, 400, 600]
    assert records[-1]["loss"] < records[0]["loss"]


def test_resume_continues_and_matches_uninterrupted(dataset, full_run, tmp_path):
    half = train_and_evaluate(_config(dataset, steps=10), tmp_path)  # "interrupted" at 10
    assert int(half.state.step) == 10
    resumed = train_and_evaluate(_config(dataset, steps=20), tmp_path)
    assert int(resumed.state.step) == 20
    assert _params_equal(resumed.state.params, full_run.state.params)
    assert sorted(ckpt_lib.Checkpointer(tmp_path).all_steps()) == [10, 20]
    steps = [r["step"] for r in read_jsonl(tmp_path) if r["split"] == "train"]
    assert steps == [5, 10, 15, 20]
    # A finished run resumed with the same steps trains no further.
    again = train_and_evaluate(_config(dataset, steps=20), tmp_path)
    assert int(again.state.step) == 20
    assert _params_equal(again.state.params, full_run.state.params)


def test_resume_from_packed_parts_on_another_machine(dataset, full_run, tmp_path):
    """A run stopped at 10 steps, its resume files packed into small parts and unpacked under
    another root (the next GPU call's machine), resumes to the uninterrupted run's params."""
    first, second = tmp_path / "call1", tmp_path / "call2"
    train_and_evaluate(_config(dataset, steps=10), first / "run")
    files = ckpt_lib.resume_files(first / "run")
    assert not any("tensorboard" in str(f) for f in files)
    parts = chunks.pack(files, first, tmp_path / "out", "runs", part_bytes=64 << 10)
    assert len(parts) > 1 and all(p.stat().st_size <= 64 << 10 for p in parts)
    with pytest.raises(FileExistsError, match="already holds"):
        chunks.pack(files, first, tmp_path / "out", "runs")
    names = chunks.unpack(tmp_path / "out", "runs", second)
    assert sorted(names) == sorted(str(f.relative_to(first)) for f in files)
    with pytest.raises(FileExistsError, match="exists"):  # never over what is there
        chunks.unpack(tmp_path / "out", "runs", second)
    resumed = train_and_evaluate(_config(dataset, steps=20), second / "run")
    assert _params_equal(resumed.state.params, full_run.state.params)


def test_unpack_refuses_members_outside_its_root(tmp_path):
    import io
    import tarfile

    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("../escape.txt")
        info.size = 2
        tar.addfile(info, io.BytesIO(b"hi"))
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / f"x{chunks.PART}000").write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match="escape.txt"):
        chunks.unpack(tmp_path / "in", "x", tmp_path / "root")
    assert not (tmp_path / "escape.txt").exists()
    with pytest.raises(FileNotFoundError, match="no y.tar.partNNN"):
        chunks.unpack(tmp_path / "in", "y", tmp_path / "root")


def test_resume_refuses_a_different_config(dataset, full_run):
    config = _config(dataset)
    config.eval.condition_fraction = 0.25
    with pytest.raises(ValueError, match="(?s)different config.*condition_fraction"):
        train_and_evaluate(config, full_run.workdir)
    config.train.allow_config_change = True
    assert int(train_and_evaluate(config, full_run.workdir).state.step) == 20
    saved = json.loads((full_run.workdir / "config.json").read_text())
    assert saved["eval"]["condition_fraction"] == 0.25


def test_host_resident_data_gives_the_same_run(dataset, full_run, tmp_path):
    config = _config(dataset)
    config.data.on_device = "never"  # indices on device, gather on the host
    result = train_and_evaluate(config, tmp_path)
    assert _params_equal(result.state.params, full_run.state.params)


def test_flat_optimizer_trains_the_same_run(dataset, full_run, tmp_path):
    """Adam on one raveled vector (fewer kernels per step): the same parameters, to float
    rounding; a tree-layout run does not resume as a flat one (a config mismatch)."""
    result = train_and_evaluate(_config(dataset, flat_optimizer=True), tmp_path)
    for x, y in zip(
        jax.tree.leaves(result.state.params), jax.tree.leaves(full_run.state.params), strict=True
    ):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    assert jax.tree.leaves(result.state.opt_state)[1].ndim == 1  # mu: one vector
    with pytest.raises(ValueError):
        train_and_evaluate(_config(dataset, steps=30, flat_optimizer=True), full_run.workdir)


def test_nan_stops_training_and_keeps_last_good_checkpoint(dataset, tmp_path):
    config = _config(dataset, debug_nan_step=13, debug_nan_modality="joint")
    with pytest.raises(NonFiniteLossError, match=r"step 13 in modalities \['joint'\]"):
        train_and_evaluate(config, tmp_path)
    checkpointer = ckpt_lib.Checkpointer(tmp_path)
    assert checkpointer.all_steps() == [10]
    _, params = checkpointer.restore_params(
        build_programs(config).init(0)["params"], which="latest"
    )
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(params))


def _expect_error(config, workdir, error, match):
    with pytest.raises(error, match=match):
        train_and_evaluate(config, workdir)
    assert not (workdir / "checkpoints").exists()  # refused before any work


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda c: setattr(c.train, "obs_max", 0), "obs_max"),
        (lambda c: setattr(c.train, "batch_size", 0), "batch_size"),
        (lambda c: setattr(c.train, "availability", "sometimes"), "availability"),
        (lambda c: setattr(c.model.modalities.image, "kind", "audio"), "kind"),
        (lambda c: setattr(c.model, "dtype", "float8"), "dtype"),
        (lambda c: setattr(c.model, "upsample_conv", "bilinear"), "upsample_conv"),
        (lambda c: setattr(c.eval, "best_metric", "accuracy"), "best_metric"),
        (lambda c: setattr(c.eval, "condition_rule", "guess"), "condition_rule"),
        (lambda c: setattr(c.train, "debug_nan_modality", "sound"), "debug_nan_modality"),
    ],
)
def test_config_errors(dataset, tmp_path, mutate, match):
    config = _config(dataset)
    if "debug_nan" in match:
        config.train.debug_nan_step = 3
    mutate(config)
    _expect_error(config, tmp_path, ValueError, match)


def test_dataset_mismatch_errors(dataset, tmp_path):
    config = _config(dataset)
    config.model.modalities.sound = vector_modality_config(3)
    _expect_error(config, tmp_path, ValueError, r"\['sound'\] are not in the dataset")

    config = _config(dataset)
    config.model.modalities.joint = vector_modality_config(8)
    _expect_error(config, tmp_path, ValueError, r"'joint': dataset shape \(7,\)")

    config = _config(dataset)
    config.model.modalities.image.shape = (24, 24, 3)  # 32 is no integer multiple of 24
    _expect_error(config, tmp_path, ValueError, "integer multiple")

    config = _config(dataset)
    config.data.eval_split = "holdout"
    _expect_error(config, tmp_path, ValueError, "split 'holdout'")

    config = _config(dataset)
    config.data.source = str(tmp_path / "missing")
    _expect_error(config, tmp_path, FileNotFoundError, "does not exist")


def test_missing_reference_data_is_a_clear_error(dataset, tmp_path, monkeypatch):
    config = _config(dataset)
    config.data.source = "reference"
    config.data.reference_src = str(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="nowhere .* does not exist"):
        trainers.train(config, tmp_path / "a")
    monkeypatch.delenv(reference_paths.REFERENCE_ENV, raising=False)
    monkeypatch.setattr(reference_paths, "DEFAULT_REFERENCE", tmp_path / "none")
    config.data.reference_src = ""
    with pytest.raises(FileNotFoundError, match="published DMBN data was not found"):
        trainers.train(config, tmp_path / "b")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_entry_point_checks_the_config_before_any_data_work(dataset, tmp_path):
    config = _config(dataset)
    config.data.source = "simulate"  # would collect episodes into <workdir>/sim
    config.train.batch_size = 0
    with pytest.raises(ValueError, match="train.batch_size must be an int >= 1"):
        trainers.train(config, tmp_path)
    assert not (tmp_path / datasets.SIMULATED_DIR).exists()


def test_registry_dispatch():
    from dmbn_jax.training.dmbn.trainer import DMBNTask

    assert isinstance(trainers.get_task("dmbn"), DMBNTask)
    with pytest.raises(ValueError, match="unknown model name"):
        trainers.get_task("transformer")


def test_reference_data_training_improves_validation(reference_data_dir, tmp_path):
    """Short CPU run on the published data (imported into the workdir, images 128 -> 16)."""
    config = _config("reference", steps=150, eval_every=150, checkpoint_every=150)
    config.data.reference_src = str(reference_data_dir)
    config.eval.chunk_episodes = 5
    result = trainers.train(config, tmp_path)  # the entry points import it first
    first, last = result.initial_eval_metrics, result.eval_metrics
    assert (tmp_path / "data" / "metadata.json").is_file()
    for cond in ("all", "image", "joint"):
        assert last[f"{cond}/image_mse"] < 0.5 * first[f"{cond}/image_mse"], cond
        assert last[f"{cond}/joint_mse"] < 0.7 * first[f"{cond}/joint_mse"], cond
    assert np.isfinite(last["loss"]) and last["loss"] < first["loss"]
