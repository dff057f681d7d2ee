"""Desired end-effector paths (the paper's section 7): p_d(t) and its rate, no Drake system.

Positions in the base frame W [m], time in seconds. Case I is eq. 47; case II
replaces each sinusoid of case I by its triangle wave (``docs/formulation.md``):
tri_sin(x) = (2/pi) asin(sin x), tri_cos(x) = (2/pi) asin(cos x), whose
derivative is taken one-sided (from the right) at the corners.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from drake_constrained.errors import ValidationError


class PathShape(str, enum.Enum):
    SMOOTH = "smooth"  # case I
    TRIANGLE = "triangle"  # case II


def _tri_sin(x: float) -> tuple[float, float]:
    """Triangle wave with sin's period, phase and unit amplitude, and its derivative.

    The derivative is +-2/pi, the sign of cos(x); at a corner (cos x = 0) it is the
    right derivative, i.e. the sign cos takes just after x.
    """
    value = (2.0 / math.pi) * math.asin(max(-1.0, min(1.0, math.sin(x))))
    c = math.cos(x)
    if abs(c) < 1e-12:
        c = -math.sin(x)  # d/dx cos = -sin: the sign cos takes just after x
    return value, math.copysign(2.0 / math.pi, c)


@dataclass(frozen=True)
class PaperPath:
    """p_d(t) = p0 + [a_x f(w t), a_y (g(2 w t) - 1), a_z f(2 w t)] (eq. 47 in metres).

    Attributes:
        p0: start point in W [m] (p_e(theta(0)) so the start error is zero).
        shape: ``smooth`` (f = sin, g = cos, case I) or ``triangle`` (case II).
        amplitude: (a_x, a_y, a_z) [m]; the paper's (0.015, 0.066, 0.030).
        period: 2 pi / omega [s]; the paper's 40 s.
    """

    p0: tuple[float, float, float]
    shape: PathShape = PathShape.SMOOTH
    amplitude: tuple[float, float, float] = (0.015, 0.066, 0.030)
    period: float = 40.0

    def __post_init__(self):
        if not (self.period > 0 and math.isfinite(self.period)):
            raise ValidationError("trajectory.period", self.period, "a positive time [s]")
        # What every evaluation reads, computed once (the same operations as in
        # each call: the same numbers): omega [rad/s], p0 as floats [m], the shape.
        # evaluate() runs ~1.3 times per control step.
        object.__setattr__(self, "_omega", 2.0 * math.pi / self.period)
        object.__setattr__(self, "_origin", tuple(float(x) for x in np.asarray(self.p0)))
        object.__setattr__(self, "_smooth", PathShape(self.shape) is PathShape.SMOOTH)

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(p_d(t), p_d_dot(t)) in W, [m] and [m/s]."""
        w = self._omega
        ax, ay, az = self.amplitude
        x0, y0, z0 = self._origin
        # p0 + p component by component: the IEEE sums numpy's p0 + p would give.
        if self._smooth:
            s1, c1 = math.sin(w * t), math.cos(w * t)
            s2, c2 = math.sin(2 * w * t), math.cos(2 * w * t)
            p = (x0 + ax * s1, y0 + ay * (c2 - 1.0), z0 + az * s2)
            v = (ax * w * c1, -2 * ay * w * s2, 2 * az * w * c2)
        else:
            f1, df1 = _tri_sin(w * t)
            f2, df2 = _tri_sin(2 * w * t)
            # tri_cos(x) = tri_sin(x + pi/2).
            g2, dg2 = _tri_sin(2 * w * t + math.pi / 2)
            p = (x0 + ax * f1, y0 + ay * (g2 - 1.0), z0 + az * f2)
            v = (ax * w * df1, 2 * ay * w * dg2, 2 * az * w * df2)
        return np.array(p), np.array(v)

    @classmethod
    def from_settings(cls, settings, p0) -> PaperPath:
        """The path of a scenario's ``trajectory`` section (shape, amplitude, period)
        starting at ``p0`` (3,) [m] in W."""
        return cls(
            p0=tuple(p0),
            shape=PathShape(settings.shape),
            amplitude=settings.amplitude,
            period=settings.period,
        )
