"""No ticket numbers in code, configs, scripts, notebooks, docs or the output they write: a
finding is named by what it is (docs/results/<topic>.md), not by the ticket that asked for it."""

from __future__ import annotations

import pathlib
import re
import subprocess

REPO = pathlib.Path(__file__).resolve().parents[1]
TICKET = re.compile(r"\bissue ?#?[0-9]+|issue[0-9]+_", re.IGNORECASE)
SUFFIXES = {".py", ".md", ".sh", ".toml", ".ipynb", ".txt", ".cfg", ".json", ".yml", ".yaml"}
SKIP = {".git", ".venv", "runs", "build", "__pycache__", ".pytest_cache", ".ruff_cache"}


def _candidates() -> list[pathlib.Path]:
    """The repository's files: what git tracks or would add (ignored and excluded folders,
    such as a virtual environment or carried build folders, left out); every file outside git."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
            cwd=REPO,
            capture_output=True,
            check=True,
            text=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return sorted(REPO.rglob("*"))
    return sorted(REPO / name for name in out.split("\0") if name)


def _texts() -> list[pathlib.Path]:
    found = []
    for path in _candidates():
        parts = path.relative_to(REPO).parts
        if any(p in SKIP or p.endswith(".egg-info") for p in parts) or not path.is_file():
            continue
        if path.suffix in SUFFIXES or parts[0] == ".ci":
            found.append(path)
    return found


def ticket_mentions(text: str) -> list[str]:
    return [m.group(0) for m in TICKET.finditer(text)]


def test_the_pattern_finds_ticket_numbers():
    word = "is" + "sue"  # spelled apart so that this file passes its own test
    for text in (f"{word} 14", f"{word.title()} 16: the study", f"{word}#3", f"{word}14_notes"):
        assert ticket_mentions(text), text
    for text in ("tissue 14", "the issue's limit", f"{word}s", "reissued 3 times"):
        assert not ticket_mentions(text), text


def test_no_ticket_numbers_in_the_repository():
    paths = _texts()
    assert any(p.suffix == ".md" for p in paths) and any(p.suffix == ".py" for p in paths)
    found = [
        f"{p.relative_to(REPO)}:{n}: {m}"
        for p in paths
        for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
        for m in ticket_mentions(line)
    ]
    assert found == []
