"""Where the published DMBN data (the authors' ``data2020`` folder) is: the one lookup.

Order: a folder given explicitly (a config field or flag), else the environment variable
``DMBN_REFERENCE_DATA``, else ``../shared/reference_data/data2020`` beside the repository. Used
by the entry points (importing, training on the published data) and by the simulator's
calibration, replay and contact sheet; this module imports nothing else of the project.
"""

import os
import pathlib

REFERENCE_ENV = "DMBN_REFERENCE_DATA"
REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_REFERENCE = REPO_ROOT.parent / "shared" / "reference_data" / "data2020"
DEFAULT_HINT = (
    "Pass --config.data.source=<dataset dir> or --config.data.reference_src=<data2020 dir> "
    f"(or set ${REFERENCE_ENV})."
)
SRC_FLAG_HINT = f"Pass --src=<data2020 dir> (or set ${REFERENCE_ENV})."  # commands with --src


def find_reference_src(
    src: str | os.PathLike = "",
    *,
    given_as: str = "config.data.reference_src",
    missing: str = "no dataset given",
    hint: str = DEFAULT_HINT,
) -> pathlib.Path:
    """The published data folder: ``src`` if given, else $DMBN_REFERENCE_DATA, else
    ``DEFAULT_REFERENCE``. FileNotFoundError naming what was tried: ``given_as`` names where
    ``src`` came from (a config field, a flag); ``missing`` (what the caller lacks) and
    ``hint`` (how to give it) word the error when nothing is found."""
    given = str(src) or os.environ.get(REFERENCE_ENV, "")
    if given:
        path = pathlib.Path(given).expanduser()
        if not path.is_dir():
            where = given_as if src else f"${REFERENCE_ENV}"
            raise FileNotFoundError(f"reference data folder {path} ({where}) does not exist")
        return path
    if DEFAULT_REFERENCE.is_dir():
        return DEFAULT_REFERENCE
    raise FileNotFoundError(
        f"{missing} and the published DMBN data was not found at {DEFAULT_REFERENCE}. {hint}"
    )


def reference_found(src: str | os.PathLike = "") -> bool:
    """Whether ``find_reference_src(src)`` finds a folder."""
    try:
        find_reference_src(src)
    except FileNotFoundError:
        return False
    return True
