"""The entry points (``python -m experiments.<name>``) and their configs (``configs/``).

What only a command does lives here, never in the library: which dataset a run uses
(datasets.py), which trainer runs and the quickstart figure after it (trainers.py), the absl
flags (cli.py for the experiment commands, runtime_flags.py for multi-process start-up and the
compilation cache).
"""
