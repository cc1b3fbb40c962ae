"""gpsexp: guided policy search under unknown dynamics (Levine & Abbeel, NIPS 2014)."""
import os as _os

# Headless rendering: MuJoCo reads MUJOCO_GL when it is first imported, so set it before
# anything in the package (or a user's script importing gpsexp first) imports mujoco.
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
