"""experiments/explore.py, the one source in git, is a command with flags and, through jupytext,
the notebook experiments/explore.ipynb: the notebook generated from it runs in a Jupyter kernel
(nbclient) with its plots inline and a 10 fps GIF, and holds the script's cells."""

from __future__ import annotations

import os
import pathlib
import runpy
import subprocess
import sys

import jax
import pytest
from jax.experimental.compilation_cache import compilation_cache
from PIL import Image

REPO = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = REPO / "experiments" / "explore.py"


def generated_notebook(out: pathlib.Path) -> pathlib.Path:
    """experiments/explore.ipynb as ``jupytext --to ipynb experiments/explore.py`` writes it,
    at ``out``."""
    jupytext = pytest.importorskip("jupytext")
    jupytext.write(jupytext.read(SCRIPT), out, fmt="ipynb")
    return out


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A DMBN trained for a few steps with the training code, and its dataset."""
    from learnable_data import write_learnable_dataset

    from experiments import cli
    from experiments.configs import experiments as experiments_config

    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    old = {n: getattr(jax.config, n) for n in names}
    jax.config.update(names[0], str(tmp_path_factory.getbasetemp() / "jax_cache"))
    jax.config.update(names[1], 0.0)
    compilation_cache.reset_cache()
    root = tmp_path_factory.mktemp("notebook")
    data = write_learnable_dataset(
        root / "data",
        num_episodes=6,
        image_size=32,
        lengths=(8, 12),
        splits={"train": [0, 1, 2], "val": [3], "test": [4, 5]},
    )
    config = experiments_config.get_config("tiny")
    common = cli.Common(workdir=root, config=config)
    cli.train_model(cli.run_config(common, "dmbn", data), root / "dmbn")
    yield root / "dmbn", data
    for n, v in old.items():
        jax.config.update(n, v)
    compilation_cache.reset_cache()


def gif_durations(path: pathlib.Path) -> list[int]:
    """Milliseconds of each stored GIF frame (Pillow merges identical neighbours, adding up
    their durations)."""
    with Image.open(path) as gif:
        out = []
        for i in range(gif.n_frames):
            gif.seek(i)
            out.append(int(gif.info["duration"]))
    return out


def test_notebook_executes_with_inline_plots_and_a_10_fps_gif(tiny_run, tmp_path, monkeypatch):
    """The .ipynb itself, in a kernel: no errors, the plot cells show PNGs inline (no backend
    forced by the library), the GIF cell shows the GIF, and the GIF plays at 10 fps."""
    nbclient = pytest.importorskip("nbclient")
    nbformat = pytest.importorskip("nbformat")
    from dmbn_jax.data import load_dataset

    workdir, data = tiny_run
    out = tmp_path / "out"
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend, as a user's
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    nb = nbformat.read(generated_notebook(tmp_path / "explore.ipynb"), as_version=4)
    # A user edits the parameters at the top (the command's flags, with the same defaults).
    top = next(c for c in nb.cells if c.cell_type == "code")
    for name, value in {"WORKDIR": workdir, "DATA": data, "EPISODES": "1,0", "OUT": out}.items():
        line = next(x for x in top.source.splitlines() if x.startswith(f"{name} = "))
        top.source = top.source.replace(line, f"{name} = {str(value)!r}")
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(REPO)}}
    )
    client.execute()

    code = [c for c in nb.cells if c.cell_type == "code"]
    errors = [o for c in code for o in c.outputs if o.output_type == "error"]
    assert errors == []
    plot_cells = [c for c in code if "plt.show()" in c.source]
    assert len(plot_cells) == 2
    for cell in plot_cells:
        kinds = [k for o in cell.outputs if o.output_type == "display_data" for k in o.data]
        assert "image/png" in kinds, cell.source[:80]
    gif_cell = next(c for c in code if "imagined_vs_true.gif" in c.source)
    assert any("image/gif" in o.get("data", {}) for o in gif_cell.outputs)

    ds = load_dataset(data)
    length = int(ds.lengths[ds.split_indices("test")][1])  # the first chosen episode
    durations = gif_durations(out / "imagined_vs_true.gif")
    assert all(d % 100 == 0 and d > 0 for d in durations), durations
    assert sum(durations) == 100 * length  # 10 fps over every step of the episode
    for name in ("joints.png", "frames.png"):
        assert (out / name).is_file()


def test_explore_as_a_command_takes_flags(tiny_run, tmp_path, monkeypatch):
    """The script's flags (here --fps 5 and --episodes) drive the same cells."""
    from dmbn_jax.data import load_dataset

    workdir, data = tiny_run
    out = tmp_path / "cmd"
    given = {"WORKDIR": str(workdir), "DATA": data, "EPISODES": "0", "FPS": 5.0, "OUT": str(out)}
    # What the command's main does with its flags' values (explore() in the script).
    namespace = runpy.run_path(str(SCRIPT), init_globals={"GIVEN": given}, run_name="explore")
    ds = load_dataset(data)
    lengths = ds.lengths[ds.split_indices("test")]
    assert namespace["EPISODES"] == [0]
    # Whole (padded) trajectories of the chosen episode, in one vmapped query.
    assert namespace["pred_image"].shape[:2] == (1, lengths.max())
    assert namespace["pred_joint"].shape == (1, lengths.max(), 7)
    durations = gif_durations(out / "imagined_vs_true.gif")
    assert sum(durations) == 200 * lengths[0] and all(d % 200 == 0 for d in durations)
    with Image.open(out / "imagined_vs_true.gif") as gif:
        assert gif.size == ((2 * 32 + 2) * 4, 32 * 4)


def test_explore_bad_parameters_are_one_line_and_write_nothing(tiny_run, tmp_path):
    """As every command: one error line, status 2, before any work (no <workdir>/explore)."""
    workdir, _ = tiny_run
    before = sorted(p.name for p in workdir.iterdir())
    cases = {
        "--episodes=a,b": "EPISODES (--episodes) must be comma-separated integers, got 'a,b'",
        "--fps=0": "FPS (--fps) must be > 0, got 0.0",
        "--fps=x": "flag --fps=x: could not convert string to float: 'x'",  # absl's parser
    }
    runs = {
        arg: subprocess.Popen(
            [sys.executable, "-m", "experiments.explore", f"--workdir={workdir}", arg],
            cwd=tmp_path,
            env={**os.environ, "PYTHONPATH": str(REPO)},
            stderr=subprocess.PIPE,
            text=True,
        )
        for arg in cases
    }
    for arg, proc in runs.items():
        err = proc.communicate(timeout=120)[1]
        assert proc.returncode == 2 and err.splitlines() == [err.strip()], err
        assert err.startswith("error: ") and cases[arg] in err, err
    assert sorted(p.name for p in workdir.iterdir()) == before
    assert list(tmp_path.iterdir()) == []


def test_the_generated_notebook_holds_the_script_cells(tmp_path):
    """What jupytext generates is the script cell for cell, and the notebook converts back to
    the same cells (the percent format loses nothing)."""
    jupytext = pytest.importorskip("jupytext")
    script = jupytext.read(SCRIPT)
    notebook = jupytext.read(generated_notebook(tmp_path / "explore.ipynb"))
    back = jupytext.reads(jupytext.writes(notebook, fmt="py:percent"), fmt="py:percent")

    def cells(nb):
        return [(c.cell_type, c.source.strip()) for c in nb.cells]

    assert cells(notebook) == cells(script) == cells(back)
    assert len(cells(script)) > 10
    assert sum(c.cell_type == "markdown" for c in notebook.cells) >= 3
