"""Classic fourth-order Runge-Kutta for diffrax (diffrax ships no plain RK4)."""

from typing import ClassVar

import diffrax
import numpy as np

_rk4_tableau = diffrax.ButcherTableau(
    a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
    b_error=np.zeros(4),
    c=np.array([0.5, 0.5, 1.0]),
)


class RK4(diffrax.AbstractERK):
    """The classic 4-stage, 4th-order method, for fixed steps (no error estimate).

    Dense output is linear between step ends; the driver saves only at step ends."""

    tableau: ClassVar[diffrax.ButcherTableau] = _rk4_tableau

    def interpolation_cls(self, *, t0, t1, y0, y1, k):
        return diffrax.LocalLinearInterpolation(t0=t0, t1=t1, y0=y0, y1=y1)

    def order(self, terms):
        return 4
