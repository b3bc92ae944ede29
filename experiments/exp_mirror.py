"""Paper 5.5 and 5.7: imagining others' actions (fig:effectimagine, fig:mirrorimagine), Table 1
(tab:my-table), and executing the imagined action.

python -m experiments.exp_mirror --config=experiments/configs/mirror.py:small --workdir=runs/mirror
python -m experiments.exp_mirror --config=experiments/configs/mirror.py:paper --workdir=runs/mp

Collects our robot's own pushes and grasps (<workdir>/data, or --data), trains the image + joint
and the image-only DMBN for every seed (<workdir>/image_joint, <workdir>/image_only; reused when
re-run), simulates every scenario, gates every model and seed on its own test episodes, judges
every scenario x model x seed and writes <workdir>/results/mirror/{gate,tab_my-table,chance,
controls,summary,judgements,imitation,calibration}.{csv,md}, fig_effectimagine.png,
fig_mirrorimagine.png, info.json. Prints the gate, Table 1 (seeds that failed the gate: not
answerable; chance rates and binomial p-values beside), the controls and the imitation rates.
The same study in shards: experiments/mirror_shard.py and mirror_merge.py.

--config.source=published: the same study with the published data as the robot's own experience
(models in <workdir>/published/<kind>, results in <workdir>/results/mirror_published, with
domain_gap.{csv,md}: every model's image and joint MSE on its own published test split and on
the twin's test episodes, printed beside Table 1).
"""

from absl import app

from dmbn_jax.mirror import study as mirror_study
from experiments import entry, mirror_setup


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config, workdir, data = mirror_setup.common("exp_mirror")
    options = mirror_setup.study_options(config)
    out = mirror_setup.results_dir(workdir, mirror_setup.results_name(config, mirror_study.NAME))
    with out:
        dataset = mirror_setup.training_dataset(config, workdir, data)
        labels, gap = mirror_setup.truth(config, workdir, dataset, "exp_mirror")
        models = mirror_setup.train_models(config, workdir, dataset)
        observations = mirror_setup.observations(config)
        table = mirror_study.run(models, dataset, observations, options, out, labels, gap)
    for name in ("gate", "chance"):
        print((out.final / f"{name}.md").read_text())
    print(table)
    mirror_setup.print_domain_gap(out.final)
    for name in ("controls", "imitation"):
        if (out.final / f"{name}.md").exists():
            print((out.final / f"{name}.md").read_text())


if __name__ == "__main__":
    entry.run(main)
