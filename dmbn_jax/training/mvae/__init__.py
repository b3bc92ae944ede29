"""The MVAE baseline's trainer (train.py); its network is dmbn_jax/baselines/mvae.py."""
