"""Paper 5.5 and 5.7: imagining others' actions (fig:effectimagine, fig:mirrorimagine), Table 1
(tab:my-table), and executing the imagined action.

python -m experiments.exp_mirror --config=experiments/configs/mirror.py:small --workdir=runs/mirror
python -m experiments.exp_mirror --config=experiments/configs/mirror.py:paper --workdir=runs/mp

Collects our robot's own pushes and grasps (<workdir>/data, or --data), trains the image + joint
and the image-only DMBN for every seed (<workdir>/image_joint, <workdir>/image_only; reused when
re-run), simulates every scenario, judges every scenario x model x seed and writes
<workdir>/results/mirror/{tab_my-table,summary,judgements,imitation,calibration}.{csv,md},
fig_effectimagine.png, fig_mirrorimagine.png, info.json. Prints Table 1 and the imitation rates.
"""

from absl import app

from dmbn_jax.mirror import study as mirror_study
from experiments import entry, mirror_setup


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config, workdir, data = mirror_setup.common("exp_mirror")
    options = mirror_setup.study_options(config)
    out = mirror_setup.results_dir(workdir, mirror_study.NAME)
    with out:
        dataset = mirror_setup.training_dataset(config, workdir, data)
        models = mirror_setup.train_models(config, workdir, dataset)
        observations = mirror_setup.observations(config)
        table = mirror_study.run(models, dataset, observations, options, out)
    print(table)
    print((out.final / "imitation.md").read_text())


if __name__ == "__main__":
    entry.run(main)
