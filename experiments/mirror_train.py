"""Collect the mirror study's data and train its models, without judging them: so that several
processes can train one study at once (one GPU shared, benchmarks/gpu_mirror.sh), after which
the three mirror commands only read the trained study.

python -m experiments.mirror_train --config=experiments/configs/mirror.py:paper --workdir=runs/mp
python -m experiments.mirror_train ... --share=1/4   # every 4th of the (kind, seed) runs
python -m experiments.mirror_train ... --kinds=      # only collect the data

Collects <workdir>/data if it is not there (as exp_mirror does; with --config.source=published:
imports the published data into <workdir>/published/data and collects <workdir>/data, the twin
episodes its domain gap is scored on), then trains the runs of its share one after another
(``mirror_setup.share``: the kinds x config.seeds runs dealt round-robin; default: all of them).
Shares train at once on one --workdir once the data exists; a share writes its seeds' summary
(<workdir>/<kind>/seed_study.json), so one run without --share after them restores every seed
and writes the whole study's summary.
"""

from absl import app, flags

from experiments import entry, mirror_setup

_SHARE = flags.DEFINE_string("share", "0/1", "i/n: train every n-th run, starting at the i-th.")
_KINDS = flags.DEFINE_list(
    "kinds", list(mirror_setup.KINDS), f"Models to train, of {mirror_setup.KINDS} (none: collect)."
)


def parse_share(text: str) -> tuple[int, int]:
    """'i/n' -> (i, n); ValueError naming the flag otherwise."""
    try:
        index, count = (int(p) for p in text.split("/"))
    except ValueError:
        raise ValueError(f"--share must be i/n (e.g. 0/4), got {text!r}") from None
    return index, count


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config, workdir, data = mirror_setup.common("mirror_train")
    runs = mirror_setup.share(config, *parse_share(_SHARE.value))
    unknown = sorted(set(_KINDS.value) - set(mirror_setup.KINDS))
    if unknown:
        raise ValueError(f"--kinds: unknown models {unknown}; use some of {mirror_setup.KINDS}")
    dataset = mirror_setup.training_dataset(config, workdir, data)
    if mirror_setup.source(config) != "twin":
        mirror_setup.twin_collection(config, workdir)  # before several shard processes start
    for kind, seeds in runs.items():
        if kind in _KINDS.value:
            mirror_setup.train_kind(config, workdir, dataset, kind, seeds)
            print(f"mirror_train: {kind} seeds {list(seeds)} trained in {workdir / kind}")


if __name__ == "__main__":
    entry.run(main)
