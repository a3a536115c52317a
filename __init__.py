"""esc-testbed: a muscle-driven MuJoCo walker wearing an assistive device tuned by extremum seeking."""
import os as _os

# dm_control picks a rendering backend at import; this package renders nothing itself, and
# headless machines have no display for GLFW. EGL imports cleanly without one.
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
