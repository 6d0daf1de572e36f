"""egokin: physics-based egocentric human pose estimation (Kin_poly) on JAX / MJX.

The public names a notebook user calls are re-exported here and from each
subpackage (`egokin.model`, `egokin.motion`, ...).
"""

__version__ = "0.1.0"

from egokin.model import PhysicsOptions, Scene, build_scene, export  # noqa: E402

__all__ = ["PhysicsOptions", "Scene", "build_scene", "export", "__version__"]
