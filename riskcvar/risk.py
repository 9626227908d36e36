"""Risk measures: VaR (the alpha-quantile) and CVaR (the tail mean above it).

Every function works on numpy arrays and on torch tensors alike (the namespace is picked from
the input), vectorized over any shape, with ``alpha`` a scalar or an array that broadcasts.

Conventions (right-tail risk, high alpha = more risk, as in the paper):

* ``VaR_a(R) = inf{z : P(R <= z) >= a}`` -- for samples, the ``ceil(a*K)``-th order statistic
  (numpy's ``inverted_cdf`` quantile).
* ``CVaR_a(R) = VaR_a + E[(R - VaR_a)_+] / (1 - a)`` (Rockafellar-Uryasev). For continuous R it
  equals the paper's ``E[R | R >= VaR_a]``; unlike that form it stays right when R has atoms,
  and traversability costs do (many cells are exactly 0 or 1). At ``a = 1`` it is ``max R``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

Array = Any  # np.ndarray | torch.Tensor

#: alpha is clamped to this where the Gaussian quantile Phi^-1(alpha) is needed.
ALPHA_MAX = 0.999
#: The range a Gaussian model's log-variance is clamped to, in its loss and in its VaR / CVaR.
LOG_VAR_RANGE = (-12.0, 4.0)


def is_torch(x: Array) -> bool:
    return isinstance(x, torch.Tensor)


def as_alpha(alpha: Array | float, like: Array) -> Array:
    """``alpha`` as an array of ``like``'s kind (dtype and device), checked to lie in [0, 1]."""
    if is_torch(like):
        a = torch.as_tensor(
            alpha, dtype=like.dtype if like.is_floating_point() else None, device=like.device
        )
        bad = bool(((a < 0) | (a > 1) | torch.isnan(a)).any())
    else:
        a = np.asarray(alpha, dtype=np.result_type(np.asarray(like).dtype, np.float32))
        bad = bool(((a < 0) | (a > 1) | np.isnan(a)).any())
    if bad:
        raise ValueError("alpha must lie in [0, 1]")
    return a


def _sort(x: Array, axis: int) -> Array:
    return torch.sort(x, dim=axis).values if is_torch(x) else np.sort(x, axis=axis)


def _take(x: Array, idx: Array, axis: int) -> Array:
    if is_torch(x):
        return torch.take_along_dim(x, idx, dim=axis)
    return np.take_along_axis(x, idx, axis)


def _order_index(alpha: Array, k: int, shape: tuple[int, ...], axis: int, like: Array) -> Array:
    """0-based index of the ceil(alpha*k)-th order statistic, shaped to gather along ``axis``."""
    if is_torch(like):
        idx = torch.clamp(torch.ceil(alpha * k).long() - 1, 0, k - 1)
        idx = torch.broadcast_to(idx.unsqueeze(axis), shape)
    else:
        idx = np.clip(np.ceil(alpha * k).astype(np.int64) - 1, 0, k - 1)
        idx = np.broadcast_to(np.expand_dims(idx, axis), shape)
    return idx


def empirical_var(samples: Array, alpha: Array | float, axis: int = 0) -> Array:
    """Empirical VaR of ``samples`` along ``axis``; ``alpha`` broadcasts against the other axes."""
    axis = axis % samples.ndim
    a = as_alpha(alpha, samples)
    k = samples.shape[axis]
    if k == 0:
        raise ValueError("empirical_var needs at least one sample along the axis")
    rest = tuple(s for i, s in enumerate(samples.shape) if i != axis)
    a = torch.broadcast_to(a, rest) if is_torch(samples) else np.broadcast_to(a, rest)
    shape = (*samples.shape[:axis], 1, *samples.shape[axis + 1 :])
    idx = _order_index(a, k, shape, axis, samples)
    out = _take(_sort(samples, axis), idx, axis)
    return out.squeeze(axis) if is_torch(out) else np.squeeze(out, axis)


def empirical_var_cvar(samples: Array, alpha: Array | float, axis: int = 0) -> tuple[Array, Array]:
    """Empirical VaR and CVaR (Rockafellar-Uryasev superquantile) of ``samples`` along
    ``axis``: the CVaR is the VaR plus its tail excess, so one sort gives both."""
    axis = axis % samples.ndim
    a = as_alpha(alpha, samples)
    var = empirical_var(samples, a, axis)
    tail = 1.0 - a  # at alpha = 1 the excess is 0 and CVaR = VaR = max
    if is_torch(samples):
        excess = relu(samples - var.unsqueeze(axis)).mean(dim=axis)
        return var, var + excess / torch.clamp(tail, min=1e-12)
    excess = relu(samples - np.expand_dims(var, axis)).mean(axis=axis)
    return var, var + excess / np.maximum(tail, 1e-12)


def empirical_cvar(samples: Array, alpha: Array | float, axis: int = 0) -> Array:
    """Empirical CVaR (Rockafellar-Uryasev superquantile) of ``samples`` along ``axis``."""
    return empirical_var_cvar(samples, alpha, axis)[1]


#: Giles (2010), "Approximating the erfinv function" (GPU Computing Gems), single precision:
#: erfinv(x) = x * p(w), w = -log((1 - x)(1 + x)), one polynomial of w - 2.5 for w < 5 and
#: one of sqrt(w) - 3 beyond (Horner order, highest power first).
# fmt: off
_GILES_CENTRAL = (2.81022636e-08, 3.43273939e-07, -3.5233877e-06, -4.39150654e-06,
                  0.00021858087, -0.00125372503, -0.00417768164, 0.246640727, 1.50140941)
_GILES_TAIL = (-0.000200214257, 0.000100950558, 0.00134934322, -0.00367342844, 0.00573950773,
               -0.0076224613, 0.00943887047, 1.00167406, 2.83297682)
# fmt: on


def _horner(coefficients: tuple[float, ...], w: Array) -> Array:
    p = w * 0.0 + coefficients[0]
    for c in coefficients[1:]:
        p = p * w + c
    return p


def ndtri_composable(a: Array) -> Array:
    """Phi^-1(a) from operators every runtime has (log, sqrt, polynomials, a select): ONNX has
    no erfinv / ndtri, torch exports neither. ``Phi^-1(a) = sqrt(2) erfinv(2a - 1)`` with
    Giles' single-precision erfinv, its ``(1 - x)(1 + x)`` written ``4a(1 - a)`` so that no
    precision is lost near 0 and 1; within 1e-6 of the exact value for a in [1e-3, 0.999]."""
    x = 2.0 * a - 1.0
    w = -_log(4.0 * a * (1.0 - a))
    w = torch.clamp(w, min=0.0) if is_torch(w) else np.maximum(w, 0.0)  # rounding at a = 0.5
    central = _horner(_GILES_CENTRAL, w - 2.5)
    tail = _horner(_GILES_TAIL, (torch.sqrt(w) if is_torch(w) else np.sqrt(w)) - 3.0)
    p = torch.where(w < 5.0, central, tail) if is_torch(w) else np.where(w < 5.0, central, tail)
    return math.sqrt(2.0) * p * x


def _ndtri(a: Array) -> Array:
    if is_torch(a):
        if torch.onnx.is_in_onnx_export():
            return ndtri_composable(a)
        return torch.special.ndtri(a)
    from scipy.special import ndtri

    a = np.asarray(a)
    if a.size > 1 and a.min() == a.max():  # a constant alpha image (the usual case): one value
        return np.full(a.shape, ndtri(a.flat[0]), dtype=np.result_type(a, np.float32))
    return ndtri(a)


def _log(x: Array) -> Array:
    return torch.log(x) if is_torch(x) else np.log(x)


def _exp(x: Array) -> Array:
    return torch.exp(x) if is_torch(x) else np.exp(x)


def relu(x: Array) -> Array:
    """``max(x, 0)`` for either kind of array."""
    return torch.relu(x) if is_torch(x) else np.maximum(x, 0.0)


def gaussian_var(mu: Array, sigma: Array, alpha: Array | float) -> Array:
    """VaR of N(mu, sigma^2): ``mu + sigma * Phi^-1(alpha)`` (alpha clamped to 1e-3..ALPHA_MAX)."""
    a = _clamp_alpha(as_alpha(alpha, mu))
    return mu + sigma * _ndtri(a)


def gaussian_cvar(mu: Array, sigma: Array, alpha: Array | float) -> Array:
    """CVaR of N(mu, sigma^2): ``mu + sigma * phi(z) / (1 - alpha)``, ``z = Phi^-1(alpha)``."""
    a = _clamp_alpha(as_alpha(alpha, mu))
    z = _ndtri(a)
    pdf = _exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
    return mu + sigma * pdf / (1.0 - a)


def handcrafted_var_cvar(
    mu: Array,
    sigma: Array,
    alpha: Array | float,
    support: tuple[float, float] | None = None,
    atom_snap: float = 0.0,
) -> tuple[Array, Array]:
    """The handcrafted baseline: Gaussian VaR and CVaR of the mapping pipeline's (mu, sigma),
    projected onto the cost ``support`` (low, high) when given, as the models' outputs are --
    training, evaluation and deployment all score it through this one function (the test
    with the model's ``atom_snap`` too: ``project_onto_support``)."""
    return project_onto_support(gaussian_var(mu, sigma, alpha), gaussian_cvar(mu, sigma, alpha),
                                support, atom_snap)  # fmt: skip


def project_onto_support(
    var: Array, cvar: Array, support: tuple[float, float] | None, atom_snap: float = 0.0
) -> tuple[Array, Array]:
    """VaR and CVaR clamped onto the cost ``support`` (low, high; None: unchanged), and a VaR
    within ``atom_snap`` of either end put on it, CVaR kept >= VaR.

    Costs lie in the support, so the clamp can only bring a prediction closer to any of them.
    The snap is for the atoms: most cells' costs sit exactly at 0 (free) or 1 (lethal) in many
    draws, and a quantile there *is* the atom, but a network's smooth output lands a few
    hundredths off it -- where every draw on the atom counts as strictly below the VaR (the
    randomized implied alpha rises above alpha) and the error grows."""
    if support is None:
        return var, cvar
    lo, hi = support
    torch_in = is_torch(var)
    var, cvar = (x.clamp(lo, hi) if torch_in else np.clip(x, lo, hi) for x in (var, cvar))
    if atom_snap <= 0:
        return var, cvar
    where, maximum = (torch.where, torch.maximum) if torch_in else (np.where, np.maximum)
    low, high = (var.new_full((), lo), var.new_full((), hi)) if torch_in else (lo, hi)
    var = where(var <= lo + atom_snap, low, where(var >= hi - atom_snap, high, var))
    return var, maximum(cvar, var)


def _clamp_alpha(a: Array) -> Array:
    """Keep Phi^-1 finite: alpha in [1 - ALPHA_MAX, ALPHA_MAX]."""
    lo = 1.0 - ALPHA_MAX
    return torch.clamp(a, lo, ALPHA_MAX) if is_torch(a) else np.clip(a, lo, ALPHA_MAX)


def pinball(error: Array, alpha: Array | float) -> Array:
    """Koenker-Bassett check function of ``error = R - VaR``: ``a*e_+ + (1-a)*(-e)_+``.

    The paper writes ``(1-a)(R-V)_-`` with ``(x)_- = min(x, 0)``, which is negative and would
    reward under-prediction; this is the intended (and standard) non-negative form.
    """
    return alpha * relu(error) + (1.0 - alpha) * relu(-error)


def ru_cvar_score(r: Array, var: Array, alpha: Array | float) -> Array:
    """The paper's per-sample CVaR score ``V + (R - V)_+ / (1 - a)``; its mean is CVaR_a at the
    true VaR (Rockafellar-Uryasev). alpha is clamped to ALPHA_MAX so a = 1 stays finite."""
    a = as_alpha(alpha, r)
    a = torch.clamp(a, max=ALPHA_MAX) if is_torch(a) else np.minimum(a, ALPHA_MAX)
    return var + relu(r - var) / (1.0 - a)


def fz_score(r: Array, var: Array, cvar: Array, alpha: Array | float) -> Array:
    """A strictly consistent joint score of the upper-tail pair (VaR_a, CVaR_a) of R.

    The Fissler-Ziegel (2016) family for (VaR, expected shortfall), written for the upper tail
    (apply it to -R at level 1 - a), with G1 = 0 and the strictly convex, increasing
    ``G2(x) = exp(x)`` of ``x = -CVaR``, plus ``exp(-R)`` so that the score is >= 0 and 0 only
    for ``V = C = R``::

        S(V, C, R) = exp(-C) * (V + (R - V)_+ / (1 - a) - C - 1) + exp(-R)

    Its expectation is minimised only by the true pair: over V (for any C) at the a-quantile,
    because ``V + E(R - V)_+ / (1 - a)`` is the Rockafellar-Uryasev objective, whose minimum is
    CVaR_a; then over C at that minimum. Unlike the FZ0 score (``log(-ES)``) it stays finite for
    costs in [0, 1] with atoms at 0 and 1, and predicting V = C = 1 everywhere is not optimal.
    """
    s = ru_cvar_score(r, var, alpha)
    return _exp(-cvar) * (s - cvar - 1.0) + _exp(-r)
