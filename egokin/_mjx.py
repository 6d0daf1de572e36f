"""`mujoco.mjx`, imported once without its import-time chatter.

mujoco-mjx 3.17 prints "Failed to import warp" to stdout when the optional
Warp backend is absent (egokin uses the JAX implementation), which would
pollute every command's output; the import is silenced here and everything
in egokin imports `mjx` from this module.
"""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
  from mujoco import mjx  # noqa: F401
