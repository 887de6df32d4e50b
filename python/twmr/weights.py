"""The default LQR weights: their one home.

A scenario's controller without ``gains`` or ``q`` is designed with :data:`PITCH_Q` and
:data:`PITCH_R` (the paper's), its yaw loop without ``gains`` or ``q`` with :data:`YAW_Q` and
:data:`YAW_R`; ``twmr design lqr``, ``dlqr`` and ``margins`` start from the pitch pair, and
``twmr tune optimize`` from a scenario's own ``q`` or these. A module of constants only, so that
the command line reads them without importing numpy.
"""

from __future__ import annotations

from typing import Final

#: diag(Q) of the pitch design, for the state ``[x, xdot, theta, thetadot]`` (SI units).
PITCH_Q: Final[tuple[float, float, float, float]] = (50.0, 0.1, 500.0, 1.0)
#: R of the pitch design, for the torque [N m].
PITCH_R: Final[float] = 1.0
#: diag(Q) of the yaw design, for ``[heading error, yaw-rate error]``
#: [(N m)^2/rad^2, (N m)^2 s^2/rad^2].
YAW_Q: Final[tuple[float, float]] = (1.0, 0.02)
#: R of the yaw design, for the differential torque [N m].
YAW_R: Final[float] = 1.0
