"""The paper's experiments as library functions: metrics, t-SNE, figures, result tables, one
module per experiment (long_term 5.1, missing_modality 5.2, horizon 5.3, latent 5.4, tsne_all
appendix D) and the query-speed benchmark. Commands: experiments/exp_*.py."""
