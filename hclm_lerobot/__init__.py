"""hclm_lerobot: HCLM cooperative loco-manipulation with two Go2+ARX5 robots, as a LeRobot extension.

Conventions, stated once for the whole package (see ``geometry/__init__.py``):
quaternions are ``(w, x, y, z)``; a transform ``T_a_b`` is the pose of frame ``b`` expressed in
frame ``a``; SI units everywhere, angles in radians.
"""

import os as _os

# Offscreen rendering on the CPU unless the user chose a GL backend (must precede any mujoco import).
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
