"""From a geometric quantity to a cost in [0, 1], with its uncertainty, and the combination.

Every component uses the same linear ramp between a safe and a lethal threshold,

    c(x) = clip((x - safe) / (lethal - safe), 0, 1),

0 at or below ``safe``, 1 at or above ``lethal``. When x is uncertain, ``X ~ N(x, s^2)``, the
clipped ramp's first two moments have closed forms (``u = (X - safe) / (lethal - safe)
~ N(a, b^2)``, ``G(t) = t Phi(t) + phi(t)`` and ``H(t) = ((t^2 - 1) Phi(t) + t phi(t)) / 2``
the antiderivatives of ``Phi`` and ``t Phi(t)``, ``t1 = a / b``, ``t0 = (a - 1) / b``):

    E[c]   = b (G(t1) - G(t0))
    E[c^2] = 2 b (a (G(t1) - G(t0)) - b (H(t1) - H(t0)))

(from ``E[c] = int_0^1 P(u > t) dt`` and ``E[c^2] = int_0^1 2 t P(u > t) dt``), so the
component's standard deviation is exact for a Gaussian input, saturation included: a flat
floor whose slope is near 0 gets a small sigma, not the 0 of a linearisation.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from scipy.special import ndtr

_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
COMBINE = ("noisy_or", "max")


def ramp(x: np.ndarray, safe: float, lethal: float) -> np.ndarray:
    """``clip((x - safe) / (lethal - safe), 0, 1)``."""
    if not lethal > safe:
        raise ValueError(f"a cost ramp needs lethal > safe, got safe={safe}, lethal={lethal}")
    return np.clip((x - safe) / (lethal - safe), 0.0, 1.0)


def _pdf(t: np.ndarray) -> np.ndarray:
    """The standard normal density, in place of ``t``'s square."""
    out = np.multiply(t, t)
    out *= -0.5
    np.exp(out, out=out)
    out *= _INV_SQRT_2PI
    return out


def ramp_moments(
    x: np.ndarray, sd: np.ndarray, safe: float, lethal: float
) -> tuple[np.ndarray, np.ndarray]:
    """(E[c], E[c^2]) of the ramp of ``X ~ N(x, sd^2)`` (the module's closed forms).

    Where the Gaussian lies more than 8 sd beyond one end of the ramp (or sd is 0) the moments
    are those of the certain value; only the rest is computed, as ``G`` and ``H`` expanded
    with ``a = b t1`` and ``a - 1 = b t0``:

        E[c]   = a Phi(t1) - (a - 1) Phi(t0) + b (phi(t1) - phi(t0))
        E[c^2] = (a^2 + b^2) (Phi(t1) - Phi(t0)) + Phi(t0) + b (a phi(t1) - (a + 1) phi(t0))

    which needs fewer operations than the antiderivatives (the normal CDF and density dominate).
    """
    span = lethal - safe
    a = np.asarray(x, dtype=np.float64) - safe
    a /= span
    b = np.asarray(sd, dtype=np.float64) / span
    m1 = np.clip(a, 0.0, 1.0)
    m2 = m1 * m1
    live = np.flatnonzero((b > 1e-9) & (a > -8.0 * b) & (a < 1.0 + 8.0 * b))
    if len(live):
        al, bl = a[live], b[live]
        t1, t0 = al / bl, al - 1.0
        t0 /= bl
        cdf1, cdf0, pdf1, pdf0 = ndtr(t1), ndtr(t0), _pdf(t1), _pdf(t0)
        first = al * cdf1
        first -= (al - 1.0) * cdf0
        first += bl * (pdf1 - pdf0)
        np.clip(first, 0.0, 1.0, out=first)
        pdf1 *= al
        pdf0 *= al + 1.0
        pdf1 -= pdf0
        pdf1 *= bl
        cdf1 -= cdf0
        cdf1 *= al * al + bl * bl
        cdf1 += cdf0
        cdf1 += pdf1
        m1[live] = first
        first *= first
        m2[live] = np.clip(cdf1, first, 1.0, out=cdf1)
    return m1, m2


def combine(
    costs: list[np.ndarray], moments: list[tuple[np.ndarray, np.ndarray]] | None, how: str
) -> tuple[np.ndarray, np.ndarray | None]:
    """Combine component costs into mu, and (with ``moments``) their std into sigma.

    ``noisy_or``: ``mu = 1 - prod(1 - c_k)``, the failure probability if each component were
    an independent failure; any lethal component makes it 1, small ones add up. Its variance
    for independent components is exact: ``prod E[(1 - c_k)^2] - prod (1 - E c_k)^2``.
    ``max``: ``mu = max c_k``, sigma that of the component attaining it (an approximation).
    """
    if how not in COMBINE:
        raise ValueError(f"combine must be one of {COMBINE}, got '{how}'")
    if how == "noisy_or":  # products in component order, as a product over a stack would be
        mu = 1.0 - _product(1.0 - c for c in costs)
        if moments is None:
            return mu, None
        second = _product(1.0 - 2.0 * m1 + m2 for m1, m2 in moments)
        first = _product(1.0 - m1 for m1, _ in moments)
        return mu, np.sqrt(np.maximum(second - first * first, 0.0))
    stack = np.stack(costs)
    mu = stack.max(axis=0)
    if moments is None:
        return mu, None
    sd = np.stack([np.sqrt(np.maximum(m2 - m1 * m1, 0.0)) for m1, m2 in moments])
    pick = np.argmax(stack, axis=0)[None]
    return mu, np.take_along_axis(sd, pick, axis=0)[0]


def _product(factors: Iterable[np.ndarray]) -> np.ndarray:
    """The elementwise product of ``factors``, in order, without stacking them."""
    factors = iter(factors)
    out = np.array(next(factors), dtype=np.float64)
    for f in factors:
        out *= f
    return out
