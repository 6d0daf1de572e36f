"""`mujoco.mjx`, imported once without its import-time chatter.

mujoco-mjx 3.17 prints "Failed to import warp" to stdout when the optional
Warp backend is absent (egokin's default is MJX's JAX implementation;
`PhysicsOptions.mjx_impl = "warp"` picks MuJoCo Warp), which would
pollute every command's output; the import is silenced here and everything
in egokin imports `mjx` from this module.
"""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
  from mujoco import mjx  # noqa: F401

try:  # MuJoCo Warp (optional): warnings only, no per-kernel load lines
  import warp as _warp
  _warp.config.log_level = _warp.LOG_WARNING
except ImportError:
  pass
