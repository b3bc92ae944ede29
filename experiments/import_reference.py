"""Import the DMBN authors' published data into our dataset format.

python -m experiments.import_reference --src=/work/shared/reference_data/data2020 \
    --out=runs/data/reference [--overwrite]
python -m experiments.import_reference --src=... --check_alignment   # frame/joint offset table
"""

import time

from absl import app, flags

from dmbn_jax.data import format_summary
from dmbn_jax.data.reference_alignment import format_alignment, measure_alignment
from dmbn_jax.data.reference_import import FRAME_OFFSET, frame_report, import_reference
from experiments import console, entry

_SRC = flags.DEFINE_string("src", None, "data2020 directory (<demo>/<grasp|move>/...) (required).")
_OUT = flags.DEFINE_string(
    "out", None, "Output dataset directory, must not exist (required unless --check_alignment)."
)
_OVERWRITE = flags.DEFINE_bool("overwrite", False, "Replace an existing dataset at --out.")
_FRAME_OFFSET = flags.DEFINE_integer(
    "frame_offset", FRAME_OFFSET, "Frame paired with joint row 0 (see reference_import.py)."
)
_WORKERS = flags.DEFINE_integer("workers", 2, "Threads decoding JPEGs.")
_CHECK_ALIGNMENT = flags.DEFINE_bool(
    "check_alignment", False, "Only print which frame offset matches the joint rows best."
)
flags.mark_flags_as_required(["src"])
app.call_after_init(console.setup)  # plain log lines


def main(argv: list[str]) -> None:
    del argv
    if _CHECK_ALIGNMENT.value:
        print(format_alignment(measure_alignment(_SRC.value, workers=_WORKERS.value)))
        return
    if _OUT.value is None:
        raise ValueError("--out is required (unless --check_alignment)")
    start = time.perf_counter()
    try:
        ds = import_reference(
            _SRC.value,
            _OUT.value,
            overwrite=_OVERWRITE.value,
            frame_offset=_FRAME_OFFSET.value,
            workers=_WORKERS.value,
        )
    except FileExistsError as err:  # the library names its argument; a user passes the flag
        raise FileExistsError(str(err).replace("overwrite=True", "--overwrite")) from None
    print(format_summary(ds))
    print(frame_report(ds))
    print(f"wall time: {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    entry.run(main)
