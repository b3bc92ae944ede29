"""The paper's experiments as library functions: metrics, t-SNE, result tables, evaluation sets
(``eval_sets``), the models they query (``models``) and the baseline rows (``comparison``), one
module per experiment (long_term 5.1, missing_modality 5.2, horizon 5.3, latent 5.4, tsne_all
appendix D, ablation).

Each experiment's ``run`` takes its model(s) (``models.Model``; ``models.Trainable`` for the two
that train their own), the dataset, its ``Options`` (``eval_sets.EvalOptions`` plus its own) and
the ``results.ResultsDir`` to write to. Finding or training the models, the dataset and the flags
are the commands' job: experiments/exp_*.py, experiments/cli.py.
"""
