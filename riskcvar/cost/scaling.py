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

from collections.abc import Iterable

import numpy as np

import riskcvar.cost.kernels as kernels

COMBINE = ("noisy_or", "max")


def ramp(x: np.ndarray, safe: float, lethal: float) -> np.ndarray:
    """``clip((x - safe) / (lethal - safe), 0, 1)``."""
    if not lethal > safe:
        raise ValueError(f"a cost ramp needs lethal > safe, got safe={safe}, lethal={lethal}")
    return np.clip((x - safe) / (lethal - safe), 0.0, 1.0)


def ramp_moments(
    x: np.ndarray, sd: np.ndarray, safe: float, lethal: float
) -> tuple[np.ndarray, np.ndarray]:
    """(E[c], E[c^2]) of the ramp of ``X ~ N(x, sd^2)`` (the module's closed forms), float64.

    Where the Gaussian lies more than 8 sd beyond one end of the ramp (or sd is 0) the moments
    are those of the certain value; the rest is computed as ``G`` and ``H`` expanded with
    ``a = b t1`` and ``a - 1 = b t0``, which needs fewer operations than the antiderivatives
    (the normal CDF and density dominate), one cell at a time (``kernels.ramp_moments``):

        E[c]   = a Phi(t1) - (a - 1) Phi(t0) + b (phi(t1) - phi(t0))
        E[c^2] = (a^2 + b^2) (Phi(t1) - Phi(t0)) + Phi(t0) + b (a phi(t1) - (a + 1) phi(t0))
    """
    x, sd = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(sd, np.float64))
    m1, m2 = kernels.ramp_moments(x.ravel(), sd.ravel(), float(safe), float(lethal))
    return m1.reshape(x.shape), m2.reshape(x.shape)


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
