"""The MuJoCo world: scene, calibration, scripted actions, MJX rollouts, rendering, collection."""

import contextlib
import io

# What MJX prints at import when its optional GPU backend (warp) is not installed: every CPU
# machine, so no news (and noise in every command's --help).
WARP_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def import_mjx():
    """``mujoco.mjx``, imported without its `WARP_NOTICES` (anything else it prints is kept)."""
    with contextlib.redirect_stdout(io.StringIO()) as said:
        from mujoco import mjx
    for line in said.getvalue().splitlines():
        if not line.startswith(WARP_NOTICES):
            print(line)
    return mjx
