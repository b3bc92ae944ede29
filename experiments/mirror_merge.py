"""Compose the mirror study's tables from its shard files (experiments/mirror_shard.py):
<workdir>/results/mirror/{gate,tab_my-table,chance,summary,judgements,imitation,calibration}
.{csv,md}, the shards' figures, info.json (the shards merged and those missing). Prints the
gate table, Table 1 with chance rates and p-values, and names the missing shards. With
--config.source=published: the published source's shards, into results/mirror_published, with
its domain-gap table printed beside Table 1 (a table per source; the other source's shards in
the same workdir are left alone).

python -m experiments.mirror_merge --config=experiments/configs/mirror.py:tiny --workdir=W
"""

from __future__ import annotations

import shutil

from absl import app

from dmbn_jax.io import shards
from dmbn_jax.mirror import gate as mirror_gate
from dmbn_jax.mirror import shards as mirror_shards
from dmbn_jax.mirror import study as mirror_study
from experiments import entry, mirror_setup, mirror_shard


def main(argv: list[str]) -> None:
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    config, workdir, _ = mirror_setup.common("mirror_merge", reads_data=False)
    every = mirror_shard.study(config)
    found, missing = shards.read_shards(workdir, every)
    if not found:
        raise ValueError(f"no finished shard under {workdir / shards.SHARDS_DIR}")
    out = mirror_setup.results_dir(workdir, mirror_setup.results_name(config, "mirror"))
    with out:
        results = {name: data["result"] for name, data in found.items()}
        table = mirror_shards.compose(results, out)
        figures = mirror_shard.figures_dir(config, workdir)
        for png in sorted(figures.glob("*.png")) if figures.is_dir() else ():
            shutil.copyfile(png, out.path(png.name))
        out.write_json(
            "info.json",
            {
                "experiment": "5.5 / 5.7 mirror responses, Table 1, executed imitation (merged)",
                "source": mirror_setup.source(config),
                "shards_merged": {
                    n: {"seconds": d["seconds"], "host": d["host"]} for n, d in found.items()
                },  # fmt: skip
                "shards_missing": missing,
                "thresholds": mirror_study.stated_rules(mirror_setup.study_options(config)),
                "gate": mirror_gate.GATE_RULES,
            },
        )
    print((out.final / "gate.md").read_text() if (out.final / "gate.md").exists() else "")
    print(table)
    mirror_setup.print_domain_gap(out.final)
    if missing:
        print(f"mirror_merge: {len(missing)} of {len(every)} shards missing: {', '.join(missing)}")
    else:
        print(f"mirror_merge: all {len(every)} shards merged")


if __name__ == "__main__":
    entry.run(main)
