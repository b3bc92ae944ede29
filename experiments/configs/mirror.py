"""The mirror-system experiments (paper 5.5-5.7, Table 1, appendix A): data, models, seeds and
scenarios, in three sizes.

--config=experiments/configs/mirror.py:paper  128x128 images, the paper's model; one GPU
--config=experiments/configs/mirror.py:small  64x64 images, a small model; the whole study
                                              (collection, 2 x 10 seeds, judging) on 2 CPU cores
--config=experiments/configs/mirror.py:tiny   a few episodes, a tiny model, 2 seeds, 2 scenarios
                                              (tests and smoke runs)

Training data (``source``): 'twin', our robot's own pushes and grasps at all angles in the
default scene (``collect``, envs.collect); or 'published', the paper robot's own experience
(data2020, imported from ``reference_src``: '' = $DMBN_REFERENCE_DATA or
../shared/reference_data/data2020), its push angles from the object track and grasp angles from
the endpoint track (dmbn_jax/mirror/labels.py); its models are also scored on the twin's test
episodes (``collect``): the domain gap. Models: ``models.image_joint`` (image + joint DMBN) and
``models.image_only`` (configs/dmbn_image_only.py), each trained for every seed of ``seeds``
at once (the vmapped seed study).

Scenarios are data: ``scenarios.<name>`` = the scene (the preset ``variant`` of
envs.scene.PRESETS, with any of its numbers overridden in ``scene``; None keeps the preset's),
the acting agent ('other', or 'self' for our robot), its action (push | grasp | pull), the
paper's angle ``theta_deg`` in the actor's frame (0 = straight ahead, away from its base;
180 = towards it), extra ``jitter_deg`` offsets, the paper's ``figure`` label and ``row``, its
Table 1 ``case`` and the ``paper`` outcome, ``cond_time`` (the normalised time the model is
told the conditioning image was seen at; -1: the frame's own) and ``control_of`` (the scenario
a control is compared with). A new case is a new value, e.g.
``--config.scenarios.case1_pull_across.theta_deg=160`` or
``--config.scenarios.case2_pull_left.scene.other_base='(0.1, 0.7, -1.2)'``.
"""

import ml_collections

from dmbn_jax.model import image_modality_config, vector_modality_config
from dmbn_jax.model.config import PAPER_JOINT_SCALE
from envs.scene import SceneConfig, override_types
from experiments.configs import collect, dmbn, dmbn_image_only, quickstart

SIZES = ("paper", "small", "tiny")
JITTER_DEG = (-20.0, -10.0, 10.0, 20.0)


def scene_overrides() -> ml_collections.ConfigDict:
    """Every SceneConfig number a scenario may override, None (the preset's) by default."""
    return ml_collections.ConfigDict(
        {k: ml_collections.FieldReference(None, field_type=t) for k, t in override_types().items()}
    )


# Normalised times of the step before contact (C MuJoCo, measured by simulating the scenarios):
# the other agent's scripted pull across at 180 (0.622), its push at 180 and our own push at 180
# (both 0.734). In our own training data this time follows the angle (correlation ~0.9).
PULL_TIME, PUSH180_TIME = 0.622, 0.734
# Our arm visible while it waits: half-way between its start pose (every training episode's
# first frame; at the start pose itself our hand touches the object the other agent acts on)
# and the folded idle pose.
_SCENE = SceneConfig()
VISIBLE_POSE = tuple(
    0.5 * (a + b) for a, b in zip(_SCENE.start_pose, _SCENE.idle_pose, strict=True)
)


def _scenario(variant, action, theta_deg, figure="", row=0, case="", paper="", agent="other"):
    return ml_collections.ConfigDict(
        {
            "variant": variant,
            "scene": scene_overrides(),
            "cond_time": -1.0,
            "control_of": "",
            "agent": agent,
            "action": action,
            "theta_deg": float(theta_deg),
            "jitter_deg": JITTER_DEG,
            "figure": figure,
            "row": row,
            "case": case,
            "paper": paper,
        }
    )


def scenarios() -> ml_collections.ConfigDict:
    """The paper's cases. Angles in the actor's frame: a push at 0 moves the object away from
    the actor (towards us when it stands across), a pull at 180 drags it towards the actor.
    Table 1 case 2's action is not named in the paper; a pull towards the actor is the reading
    in which an egocentric and an effect-based response differ."""
    s = ml_collections.ConfigDict()
    s.effect_push_across = _scenario(
        "other_across", "push", 0, "fig:effectimagine", 1, paper="effect-based"
    )
    s.effect_grasp_left = _scenario(
        "other_left", "grasp", 0, "fig:effectimagine", 2, paper="effect-based"
    )
    s.case1_pull_across = _scenario(
        "other_across", "pull", 180, "fig:mirrorimagine", 1, "case 1", "egocentric"
    )
    s.pull_hand_only = _scenario(
        "hand_only", "pull", 180, "fig:mirrorimagine", 2, paper="effect-based"
    )
    s.pull_hand_base = _scenario(
        "hand_base", "pull", 180, "fig:mirrorimagine", 3, paper="egocentric"
    )
    s.case2_pull_left = _scenario("other_left", "pull", 180, "", 0, "case 2", "egocentric")
    return s


def controls() -> ml_collections.ConfigDict:
    """Controls of case 1, each only data: the other agent pushes the object towards itself
    (push at 180) instead of pulling it; the time cue (the same image given at another time:
    that of a push at 180, of a pull, a fixed 0.5); our arm visible instead of folded away.
    Each names the scenario it is compared with (control_of)."""
    c = ml_collections.ConfigDict()

    def control(of, action="pull", cond_time=-1.0, pose=None):
        s = _scenario("other_across", action, 180)
        s.update(cond_time=float(cond_time), control_of=of)
        if pose is not None:
            s.scene.idle_pose = pose
        return s

    c.push180_across = control("case1_pull_across", action="push")
    c.push180_across_at_pull_time = control("push180_across", "push", PULL_TIME)
    c.case1_at_push180_time = control("case1_pull_across", cond_time=PUSH180_TIME)
    c.case1_at_half_time = control("case1_pull_across", cond_time=0.5)
    c.case1_arm_visible = control("case1_pull_across", pose=VISIBLE_POSE)
    return c


def generalization() -> ml_collections.ConfigDict:
    """Appendix A: our robot acting on a blue / a bigger object (the truth is known)."""
    g = ml_collections.ConfigDict()
    g.variants = ("blue_object", "big_object")
    g.episodes = 8  # per variant, pushes and grasps alternating
    g.seed = 1000  # angles drawn as in a collection with this seed (not the training seed 0)
    return g


RECIPE_KEYS = ("batch_size", "num_targets", "learning_rate", "warmup_steps", "final_lr_fraction",
               "target_sampling")  # fmt: skip


def _small_model(config: ml_collections.ConfigDict) -> None:
    """The quickstart's model and training recipe (whatever configs/quickstart.py holds)."""
    config.model = quickstart.quickstart_model_config()
    recipe = quickstart.get_config().train
    for key in RECIPE_KEYS:
        if key in recipe:
            config.train[key] = recipe[key]
    # Not the quickstart's lr schedule: the mirror's CPU-scale results (gate curves, hand rule,
    # published source) were measured with a constant lr; the late decay is unmeasured there.
    config.train.lr_schedule = "constant"
    # The authors' image std makes this model collapse to black frames on our data; the free
    # softplus std learns (docs/results/collapse.md). A recipe with a better std is kept.
    if config.model.std_param == "authors":
        config.model.std_param = "softplus"


def _tiny_model(config: ml_collections.ConfigDict) -> None:
    m = config.model
    m.latent_dim = 8
    m.decoder_dense = 32
    m.upsample_conv = "fused"
    m.modalities.image = image_modality_config(32, encoder=(4, 4, 4), decoder=(4, 4, 4), refine=())
    m.modalities.joint = vector_modality_config(
        7, scale=PAPER_JOINT_SCALE, encoder=(8,), decoder=(8,), loss_weight=0.01
    )
    config.train.update(batch_size=2, num_targets=2)


def _training(size: str, steps: int) -> ml_collections.ConfigDict:
    """The image + joint DMBN training config of a size (data.source set by the command)."""
    config = dmbn.get_config()
    if size == "small":
        _small_model(config)
    elif size == "tiny":
        _tiny_model(config)
    config.data.source = ""  # the collected dataset (set by the command)
    config.train.steps = steps
    # Observation times jittered by U(-j, j) in training (a model that cannot read the action
    # from the time an image was seen at); 0: the paper's exact times (0.1 measured at small:
    # the verdict follows the image either way; docs/results/mirror_time_jitter.md).
    config.train.time_jitter = 0.0
    config.train.update(log_every=max(steps // 10, 1), progress=False)
    # One evaluation (for the best checkpoint) half-way and one at the end (tiny: at the end).
    # Checkpoints at least every 1000 steps: a study cut short (a time limit) resumes there.
    every = steps if steps < 10 else steps // 2
    config.train.update(eval_every=every, checkpoint_every=min(every, 1000))
    config.eval.at_start = False
    config.eval.chunk_episodes = 5
    config.figure.enabled = False
    return config


def get_config(size: str = "paper") -> ml_collections.ConfigDict:
    size = size or "paper"
    if size not in SIZES:
        raise ValueError(f"unknown mirror config size {size!r}; use one of {SIZES}")
    c = ml_collections.ConfigDict()
    c.size = size
    c.seeds = "0,1,2,3,4,5,6,7,8,9"
    # 'auto': one seed after another, unless there is one device per seed (then vmapped over
    # the devices); 'vmap' | 'sequential' force it (dmbn_jax/training/dmbn/multi_seed.py: a
    # vmapped seed runs ~10x slower on an H200, ~5x on a CPU)
    c.seed_study = "auto"
    c.source = "twin"  # 'twin' | 'published': whose experience the models train on
    c.reference_src = ""  # the published data folder (source 'published'); '': the default
    c.collect = collect.get_config()  # 100 episodes: 50 pushes + 50 grasps, all angles
    c.collect.contact_sheet = False
    # The models imagine joint REFERENCES, which the judge executes: replayed as references, our
    # measured angles neither track (servo lag up to 0.17 rad) nor grip (a closed hand's
    # measured opening stops at the object): 0/8 recorded grasps lift, 8/8 from references.
    c.collect.joint_source = "reference"
    c.collect.image_size = 128 if size == "paper" else 64
    # paper: the validated 50k-step recipe (6.4M target samples; the paper: 1M steps at batch 1),
    # where the gate's image criteria first pass (docs/results/mirror_paper.md; one model shard
    # per 9-minute GPU call); small: what 2 x 10 seeds of the small model take in ~1 h of 2 CPU
    # cores.
    steps = {"paper": 50_000, "small": 1_500, "tiny": 3}[size]
    joint = _training(size, steps)
    c.models = ml_collections.ConfigDict(
        {"image_joint": joint, "image_only": dmbn_image_only.image_only(joint)}
    )
    c.scenarios = scenarios()
    for name, control in controls().items():
        c.scenarios[name] = control
    c.generalization = generalization()
    c.physics = "c"  # executions of imagined joints: C MuJoCo (float64), or 'mjx'
    # How every execution (imagined, retrieved, recorded, mean joints) commands the hand
    # (dmbn_jax/mirror/execution.py HandRule): 'reference', the hand command as given; or
    # 'gripper', closed from the first frame it comes hand_threshold (a fraction in (0, 1)) of
    # the way from open to closed; 0.5: chosen on the small model's val episodes (seed 0,
    # experiments/mirror_hand_rule.py; docs/results/mirror_hand_rule.md: no gain on test).
    # 'val': each image + joint model's rule chosen on its own val episodes, among 'reference'
    # and 'gripper' at each of `candidates` (dmbn_jax/mirror/hand_choice.py); the training-mean
    # baseline keeps 'reference'.
    c.execution = ml_collections.ConfigDict(
        {"hand": "reference", "hand_threshold": 0.5, "candidates": "0.1,0.25,0.5,0.75"}
    )
    c.figure_seed = -1  # -1: the first seed
    c.num_frames = 6
    if size == "tiny":
        c.seeds = "0,1"
        c.collect.num_episodes = 8
        c.collect.render_workers = 0
        c.collect.splits = ml_collections.ConfigDict({"train": 0.5, "val": 0.25, "test": 0.25})
        keep = ("case1_pull_across", "case2_pull_left")
        c.scenarios = ml_collections.ConfigDict({k: c.scenarios[k] for k in keep})
        for k in keep:
            c.scenarios[k].jitter_deg = (10.0,)
        c.generalization.episodes = 2
        c.num_frames = 3
    return c
