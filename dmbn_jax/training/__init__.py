"""Training: shared infrastructure here, one folder per trainer (as brax keeps ``training/``
shared with one folder per agent).

Shared (used by every trainer, public names only):
- ``run.py``: the one training setup, `run(config, workdir, dataset, task)` (lock, resume,
  dataset checks, checkpoints, logger, loop), and the `Task` a trainer supplies;
- ``loop.py``: the one training loop (`run_loop`, `LoopHooks`, `check_metrics`);
- ``checkpoint.py``: orbax checkpoints (last N + best), the run's config.json, resume checks;
- ``logging.py``: TensorBoard + JSONL metrics;
- ``train_state.py``: `TrainState`, `TrainResult`, the Adam optimizer;
- ``sharding.py``: mesh, shardings, replication, global batches, process helpers (bottom layer);
- ``distributed.py``: multi-process start-up;
- ``input_pipeline.py``: dataset checks, loading as padded trajectories, device placement;
- ``evaluate.py``: the paper's evaluation protocol and `evaluate_trajectories(..., loss_key)`;
- ``config_checks.py``: the one set of config-check helpers; ``types.py``: `TrajectoryData`.

Trainers, each a `Task` and ``train_and_evaluate(config, workdir, dataset)`` (`run` with it):
- ``dmbn/``: DMBN (settings, sampler, train step, evaluation program, train, seed study);
- ``mvae/``: the MVAE baseline (network in dmbn_jax/baselines/mvae.py).

Training never imports the simulator, the entry points or the figures (tests/test_layering.py):
the entry points (experiments/) resolve the dataset, pick the trainer and draw figures.
"""
