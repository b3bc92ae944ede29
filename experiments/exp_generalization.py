"""Appendix A (fig:expgeneral): a blue and a bigger object, our robot acting, so the truth is
known: errors against the default test set, and the judge's action and angle against the true.

python -m experiments.exp_generalization --config=experiments/configs/mirror.py:small \
    --workdir=runs/mirror

Uses (or trains, as exp_mirror does) the models under --workdir; writes
<workdir>/results/generalization/{errors,runs,summary}.{csv,md}, fig_expgeneral.png, info.json
and prints the summary.
"""

from absl import app

from dmbn_jax.mirror import generalization
from dmbn_jax.mirror import scenarios as mirror_scenarios
from experiments import entry, mirror_setup


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config, workdir, data = mirror_setup.common("exp_generalization", mirror_setup.TWIN_ONLY)
    g = config.generalization
    scenarios = generalization.generalization_scenarios(
        tuple(g.variants), int(g.episodes), int(g.seed)
    )
    options = mirror_setup.study_options(config)
    out = mirror_setup.results_dir(workdir, generalization.NAME)
    with out:
        dataset = mirror_setup.training_dataset(config, workdir, data)
        models = mirror_setup.train_models(config, workdir, dataset)
        observations = mirror_scenarios.simulate(scenarios, int(config.collect.image_size))
        table = generalization.run(models, dataset, observations, options, out)
    print(table)


if __name__ == "__main__":
    entry.run(main)
