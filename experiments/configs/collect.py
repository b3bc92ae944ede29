"""Collecting the simulated push/grasp dataset (the paper's: 100 episodes, 50 push + 50 grasp).

python -m experiments.collect --config=experiments/configs/collect.py --workdir=runs/data \
    --config.num_episodes=100 --config.variant=default
"""

import ml_collections


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.num_episodes = 100
    # Episode i performs actions[i % len(actions)]: 100 episodes = 50 push + 50 grasp.
    c.actions = ("push", "grasp")
    c.variant = "default"  # envs.scene.VARIANTS
    c.agent = "self"  # who acts: 'self' (our robot) or 'other' (needs an other_* / hand_* variant)
    c.image_size = 128  # positive multiple of 64 (envs.collect.check_image_size)
    c.seed = 0  # episode i's direction theta comes from (seed, i) only
    # Physics: 'mjx' (batched, for accelerators), 'c' (C MuJoCo, one episode at a time; much
    # faster on a CPU), 'auto' = mjx when JAX has a GPU/TPU, else c. The engine used is recorded.
    c.physics = "auto"
    # Episodes per physics batch (MJX compiles once for this size). 100 = the default dataset in
    # one MJX call; H100: 48k env-steps/s at B=100 vs 17k at B=50 (measured).
    c.batch_size = 100
    c.render_workers = 2  # processes with their own GL context; 0 renders in this process
    c.shadow_size = -1  # -1 keeps the scene's <visual><quality shadowsize> (see envs/render.py)
    c.multisamples = -1  # -1 keeps the scene's offsamples
    # The paper holds out 20%; it is split into val (model selection) and test, as the published
    # data are (train demos 0-39, val 40-44, test 45-49). Stratified by action.
    c.splits = ml_collections.ConfigDict({"train": 0.8, "val": 0.1, "test": 0.1})
    c.split_seed = 0
    # Summary only: an episode succeeds if the object moved (push) or rose (grasp) its target
    # (0.30 m, envs/actions.py) within this many metres, and did nothing else.
    c.success_tolerance = 0.1
    c.contact_sheet = True  # contact_sheet.png (episodes x views) in the workdir
    c.variant_sheet = False  # variants.png (one push/grasp of each variant; ~1 s per variant)
    return c
