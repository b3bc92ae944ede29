"""The DMBN trainer: typed settings (settings.py), batch sampler (sampler.py), pure train step
(train_step.py), evaluation program (eval_program.py), `DMBNTask` and `train_and_evaluate`
(trainer.py) and seed studies (multi_seed.py)."""
