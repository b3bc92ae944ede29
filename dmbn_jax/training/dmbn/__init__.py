"""The DMBN trainer: typed settings (settings.py), batch sampler (sampler.py), pure train step
(train_step.py), evaluation program (evaluate.py), `train_and_evaluate` (train.py) and seed
studies (multi_seed.py)."""
