"""Collecting the simulated push/grasp dataset (the paper's: 100 episodes, 50 push + 50 grasp).

python -m experiments.collect --config=experiments/configs/collect.py --workdir=runs/data \
    --config.num_episodes=100 --config.variant=default

A scene is a preset (config.variant, envs.scene.PRESETS) plus any of its numbers overridden in
config.scene (None keeps the preset's), e.g. another agent at a new place and an object of
another colour, without code:

    --config.variant=other_across --config.agent=other \
    --config.scene.other_base='(0.3, 0.4, -2.2)' --config.scene.object_rgba='(0.9, 0.1, 0.1, 1)'
"""

import ml_collections

from envs.scene import override_types


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.num_episodes = 100
    # Episode i performs actions[i % len(actions)]: 100 episodes = 50 push + 50 grasp.
    c.actions = ("push", "grasp")
    c.variant = "default"  # envs.scene.VARIANTS (presets of the numbers in config.scene)
    c.scene = ml_collections.ConfigDict(
        {k: ml_collections.FieldReference(None, field_type=t) for k, t in override_types().items()}
    )
    c.agent = "self"  # who acts: 'self' (our robot) or 'other' (needs a scene with another agent)
    c.image_size = 128  # positive multiple of 64 (envs.collect.check_image_size)
    c.seed = 0  # episode i's direction, object offset and timing come from (seed, i) only
    # The object's start spot: uniform in a disc of this radius (m) about the table spot. The
    # published episodes all start at the same spot (spread < 1e-6 m), hence 0.
    c.object_spread = 0.0
    # The 'joint' modality: 'measured' joint angles (as published) or the servo 'reference's.
    c.joint_source = "measured"
    c.vary_timing = True  # per-episode speeds (envs.actions.sample_timing), as published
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
    # (0.335 m / 0.26 m, the published medians, envs/actions.py) within this many metres, and
    # did nothing else.
    c.success_tolerance = 0.1
    c.contact_sheet = True  # contact_sheet.png in the workdir: published vs ours, then views
    # The published data (data2020) for the contact sheet's comparison rows; '' = the
    # $DMBN_REFERENCE_DATA or ../shared/reference_data/data2020 default, skipped if absent.
    c.reference_src = ""
    c.variant_sheet = False  # variants.png (one push/grasp of each variant; ~1 s per variant)
    return c
