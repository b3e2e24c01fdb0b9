"""jtservo: the NIST ICG Jacobian-transpose Cartesian servo for a seven-joint arm.

Conventions (written once, here and in the README):

* Quaternions are unit quaternions in the order (w, x, y, z).
* Twists and Cartesian forces are ordered linear first, then angular: [v; ω], [f; m].
* The world frame is the K-1607 base frame, +Z up; gravity is (0, 0, −9.80665) m/s².
* Units are SI: m, rad, s, kg, N, N·m.
* Names state frames: ``T_world_tool`` is the tool's pose in the world frame,
  ``J_world`` a Jacobian whose rows are expressed in world axes.
"""

from jtservo.exceptions import InvalidInputError, JtservoError

__all__ = ["InvalidInputError", "JtservoError"]
__version__ = "0.1.0"
