"""Paper 5.6 (fig:temp_matching): the training trajectory found by pixel matching vs the one
found by latent matching (DMBN image encodings), per seed, for both Table 1 cases.

python -m experiments.exp_template_matching --config=experiments/configs/mirror.py:small \
    --workdir=runs/mirror

Uses (or trains, as exp_mirror does) the models under --workdir; writes
<workdir>/results/template_matching/{matches,summary}.{csv,md}, fig_temp_matching.png, info.json
and prints the summary.
"""

from absl import app

from dmbn_jax.mirror import template_matching
from experiments import entry, mirror_setup


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config, workdir, data = mirror_setup.common("exp_template_matching", mirror_setup.TWIN_ONLY)
    cases = mirror_setup.case_names(config)
    out = mirror_setup.results_dir(workdir, template_matching.NAME)
    with out:
        dataset = mirror_setup.training_dataset(config, workdir, data)
        models = mirror_setup.train_models(config, workdir, dataset)
        observations = mirror_setup.observations(config, cases, jitter=False)
        table = template_matching.run(
            models, dataset, observations, out, num_frames=int(config.num_frames)
        )
    print(table)


if __name__ == "__main__":
    entry.run(main)
