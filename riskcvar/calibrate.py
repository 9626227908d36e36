"""Recalibration of the risk level: a monotone map alpha -> alpha' fed to the network for alpha.

Because alpha is an input image, a calibrated model is the same network at another alpha image:
VaR and CVaR at alpha' stay a consistent pair and spatial alpha patterns (radial) keep working.

**Batch (``fit_calibration``): isotonic recalibration of the quantile level** (Kuleshov et al.
2018). The model is run at a grid of alphas (``CALIBRATION_GRID``) on labelled samples of the
new environment; the pooled *randomized* implied alpha (``metrics.randomized_below``: costs have
atoms at 0 and 1, where the paper's ``1[R <= V]`` cannot reach alpha) gives a curve
``I(a)``, fitted monotone by isotonic regression (scipy's PAVA), anchored at I(0) = 0 and I(1) = 1
(the randomized PIT's ends), and inverted: ``alpha'(t) = I^-1(t)``. Why isotonic and not a
split-conformal quantile: the unit that is exchangeable is the sample, not the cell (cells of
one sample share one map belief and one drift), and a conformal guarantee on a per-sample
statistic would need many samples; with the 5-20 samples a new place gives, isotonic
recalibration uses every cell of every draw and is consistent as the samples grow. It has no
finite-sample guarantee; its error on new samples of the place is measured
(``riskcvar-study calibration``, ``riskcvar-calibrate``).

Where ties span a range of alphas (a VaR on an atom), the randomized PIT spreads R uniformly
over the *asked* alphas of the range, so the calibrated model's implied alpha is not the model's
curve at alpha' when the map bends inside the range. ``compose`` refines: measure the calibrated
model's curve on the same samples, fit again, and compose (a fixed-point iteration; two rounds
suffice on our data).

**Online (``adaptive_alphas``): adaptive conformal inference** (Gibbs and Candes 2021) along a
traverse in time order. After sample t's labels arrive, per target alpha,
``alpha'_{t+1} = alpha'_t + gamma (alpha - I_t(alpha'_t))``, I_t the sample's randomized implied
alpha at the alpha' it was mapped with. Since I_t(a') is 0 for a' <= 0 and 1 for a' >= 1,
alpha'_t stays in [-gamma, 1 + gamma] and, for *any* sequence of samples (no exchangeability),
``|mean_{t <= T} I_t - alpha| <= (max(alpha'_1, 1 - alpha'_1) + gamma) / (gamma T)``
(their Proposition 4.1): a finite-sample, distribution-free bound on the running implied alpha.
The bound is slow (1/(gamma T)), so by default ACI corrects a base map refitted on all labelled
samples so far (the batch recalibration, online); the bound still holds with numerator
1 + gamma.

The file (``Calibration.save`` / ``load_calibration``) is a small JSON, checked on load.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import isotonic_regression

from riskcvar.io.json_files import read_json, write_json
from riskcvar.metrics import randomized_below, safe_ratio

#: The alphas the model is run at to measure its implied-alpha curve.
CALIBRATION_GRID: tuple[float, ...] = tuple(round(0.01 * i, 2) for i in range(1, 100))
#: The ``format`` field of a calibration file, and its version.
FILE_FORMAT, FILE_VERSION = "riskcvar-calibration", 1
#: ACI's step size: ~1/gamma samples to move alpha' by the miscalibration.
ACI_STEP = 0.1
#: Rounds of ``compose`` after the first isotonic fit (see the module docstring).
REFINEMENTS = 2
#: A stored sample's VaR maps (A, H, W) at alphas (A,): ``var_at(sample index, alphas)``.
VarAt = Callable[[int, np.ndarray], np.ndarray]


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Calibration:
    """The map target alpha -> the alpha fed to the model, piecewise linear through the knots
    ``(alphas[i], model_alphas[i])`` and (0, 0), (1, 1)."""

    alphas: tuple[float, ...]
    model_alphas: tuple[float, ...]
    method: str = "isotonic"
    n_samples: int = 0
    n_values: int = 0  # labelled cells x draws it was fitted on
    source: str = ""

    def __post_init__(self) -> None:
        check_knots(self.alphas, self.model_alphas)

    def __call__(self, alpha: Any) -> Any:
        """alpha' for ``alpha`` (a number, numpy array or torch tensor, values in [0, 1])."""
        xs, ys = (0.0, *self.alphas, 1.0), (0.0, *self.model_alphas, 1.0)
        if hasattr(alpha, "detach"):  # a torch tensor: same dtype and device back
            out = np.interp(alpha.detach().cpu().numpy(), xs, ys)
            return alpha.new_tensor(out)
        out = np.interp(np.asarray(alpha, np.float64), xs, ys)
        if isinstance(alpha, np.ndarray):
            return out.astype(alpha.dtype if alpha.dtype.kind == "f" else np.float64)
        return float(out) if np.ndim(out) == 0 else out

    def to_dict(self) -> dict[str, Any]:
        """The file's JSON object (lists, not tuples: also stored as is in checkpoints)."""
        fields = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
        return {"format": FILE_FORMAT, "version": FILE_VERSION, **fields}

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    def save(self, path: str | Path) -> Path:
        return write_json(path, self.to_dict())

    @classmethod
    def from_dict(cls, d: Any, where: str = "calibration") -> Calibration:
        """A checked ``Calibration`` from a file's dict; ``CalibrationFileError`` naming
        ``where`` and the bad field otherwise."""
        if not isinstance(d, dict):
            raise CalibrationFileError(f"{where}: not a JSON object")
        if d.get("format") != FILE_FORMAT:
            raise CalibrationFileError(
                f"{where}: 'format' is {d.get('format')!r}, not {FILE_FORMAT!r}"
            )
        if d.get("version") != FILE_VERSION:
            raise CalibrationFileError(f"{where}: unknown version {d.get('version')!r}")
        unknown = set(d) - {"format", "version", *cls.__dataclass_fields__}
        if unknown:
            raise CalibrationFileError(f"{where}: unknown fields {sorted(unknown)}")
        for key in ("alphas", "model_alphas"):
            if not isinstance(d.get(key), list) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in d[key]
            ):
                raise CalibrationFileError(f"{where}: '{key}' must be a list of numbers")
        try:
            return cls(
                tuple(map(float, d["alphas"])), tuple(map(float, d["model_alphas"])),
                str(d.get("method", "isotonic")), int(d.get("n_samples", 0)),
                int(d.get("n_values", 0)), str(d.get("source", "")),
            )  # fmt: skip
        except (ValueError, TypeError) as err:
            raise CalibrationFileError(f"{where}: {err}") from None


def check_knots(alphas: Sequence[float], model_alphas: Sequence[float]) -> None:
    """Knots of a monotone map of [0, 1] onto itself: equal lengths, finite values in [0, 1],
    ``alphas`` strictly increasing, ``model_alphas`` non-decreasing."""
    a, m = np.asarray(alphas, np.float64), np.asarray(model_alphas, np.float64)
    if a.ndim != 1 or a.shape != m.shape or a.size < 1:
        raise ValueError(
            f"alphas and model_alphas must be two lists of one length, got {a.size} and {m.size}"
        )
    for name, v in (("alphas", a), ("model_alphas", m)):
        if not (np.isfinite(v).all() and (v >= 0).all() and (v <= 1).all()):
            raise ValueError(f"{name} must be finite and in [0, 1]")
    if (np.diff(a) <= 0).any():
        raise ValueError("alphas must be strictly increasing")
    if (np.diff(m) < 0).any():
        raise ValueError("model_alphas must be non-decreasing (the map is monotone)")


def load_calibration(path: str | Path) -> Calibration:
    """A calibration file, checked (``CalibrationFileError`` naming the file otherwise)."""
    d = read_json(path, "calibration", CalibrationFileError)
    return Calibration.from_dict(d, str(path))


# --- measuring and fitting -----------------------------------------------------------------


def randomized_terms(
    labels: np.ndarray, mask: np.ndarray, var: np.ndarray, alphas: Sequence[float], tol: float
) -> tuple[np.ndarray, float]:
    """One sample's (known cells x draws at or below V with ties at random, per alpha (A,);
    known cells x draws): the terms that pool into the randomized implied alpha.

    labels (K, H, W) with NaN where a draw saw nothing, mask (H, W), var (A, H, W) at ``alphas``.
    """
    cells = np.asarray(mask) > 0.5  # only known cells: a few percent of a grid
    labels = np.asarray(labels, np.float64)[:, cells]  # (K, P)
    finite = np.isfinite(labels)
    r = np.where(finite, labels, 0.0)[:, None]  # (K, 1, P)
    v = np.asarray(var, np.float64)[:, cells][None]  # (1, A, P)
    below = randomized_below(r, v, alphas, tol, alpha_axis=1)
    return np.where(finite[:, None], below, 0.0).sum(axis=(0, 2)), float(finite.sum())


def fit_calibration(
    alphas: Sequence[float],
    below: np.ndarray,
    n_known: np.ndarray,
    source: str = "",
) -> Calibration:
    """The isotonic recalibration from per-sample terms at the grid ``alphas``: below (N, A)
    and n_known (N,) (``randomized_terms``); see the module docstring."""
    a = np.asarray(alphas, np.float64)
    below, n_known = np.atleast_2d(below), np.atleast_1d(n_known)
    if below.shape != (n_known.size, a.size):
        raise ValueError(f"below {below.shape} does not match {n_known.size} samples x {a.size}")
    if n_known.sum() <= 0:
        raise ValueError("no labelled cells to calibrate on")
    implied = np.clip(below.sum(0) / n_known.sum(), 0.0, 1.0)
    curve = isotonic_regression(implied).x
    # anchored at (0, 0) and (1, 1), strictly increasing so the inverse is a function
    xs, ys = np.r_[0.0, a, 1.0], np.r_[0.0, curve, 1.0]
    ys = np.maximum.accumulate(ys) + np.linspace(0.0, 1e-9, ys.size)
    model_alphas = np.clip(np.interp(a, ys, xs), 0.0, 1.0)
    return Calibration(tuple(map(float, a)), tuple(map(float, np.maximum.accumulate(model_alphas))),
                       "isotonic", int(n_known.size), int(n_known.sum()), source)  # fmt: skip


def compose(outer: Calibration, inner: Calibration) -> Calibration:
    """alpha -> outer(inner(alpha)): ``inner`` fitted on the model already calibrated by
    ``outer`` (``refine``), at ``inner``'s knots."""
    model_alphas = np.maximum.accumulate(
        np.asarray(outer(np.asarray(inner.model_alphas)), np.float64)
    )
    return Calibration(inner.alphas, tuple(map(float, model_alphas)), f"{outer.method}, refined",
                       inner.n_samples, inner.n_values, inner.source or outer.source)  # fmt: skip


def calibrate_samples(
    var_at: VarAt,
    samples: Sequence[tuple[np.ndarray, np.ndarray]],
    tol: float,
    source: str = "",
    grid: Sequence[float] = CALIBRATION_GRID,
    refinements: int = REFINEMENTS,
    first: tuple[np.ndarray, np.ndarray] | None = None,
) -> Calibration:
    """The isotonic recalibration of a model on labelled ``samples`` ((labels (K, H, W), known
    (H, W)) each), refined ``refinements`` times on the calibrated model's own curve;
    ``first``: the uncalibrated terms (below (N, A), n_known (N,)) when already measured."""
    grid = np.asarray(grid, np.float64)

    def terms(alphas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = [randomized_terms(labels, known, var_at(j, alphas), grid, tol)
             for j, (labels, known) in enumerate(samples)]  # fmt: skip
        return np.stack([b for b, _ in t]), np.array([n for _, n in t])

    cal = fit_calibration(grid, *(first if first is not None else terms(grid)), source=source)
    for _ in range(refinements):
        cal = compose(cal, fit_calibration(grid, *terms(np.asarray(cal(grid))), cal.source))
    return cal


def implied_at(
    model_alpha: np.ndarray, alphas: Sequence[float], below: np.ndarray, n_known: np.ndarray
) -> np.ndarray:
    """Each sample's randomized implied alpha at ``model_alpha`` (N, T) from its curve measured
    at the grid ``alphas`` (below (N, A), n_known (N,)), linear between grid alphas and through
    (0, 0), (1, 1): the model run at alpha' without running it again."""
    xs = np.r_[0.0, np.asarray(alphas, np.float64), 1.0]
    model_alpha = np.asarray(model_alpha, np.float64)
    out = np.empty(model_alpha.shape)
    for i, (b, n) in enumerate(zip(below, n_known, strict=True)):
        curve = np.r_[0.0, safe_ratio(b, np.full(b.shape, n)), 1.0]
        out[i] = np.interp(model_alpha[i], xs, np.nan_to_num(curve, nan=0.0))
    return out


def adaptive_alphas(
    targets: Sequence[float],
    alphas: Sequence[float],
    below: np.ndarray,
    n_known: np.ndarray,
    gamma: float = ACI_STEP,
    refit: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Adaptive conformal inference along samples in time order (module docstring).

    Per target alpha (T,), the alpha' each sample was mapped with (N, T) -- chosen before its
    labels arrived -- and the randomized implied alpha it then had (N, T); its running mean is
    the traverse's running implied alpha (``running_mean``). ``refit``: the base map is the
    isotonic calibration on all samples so far (identity before the first), and ACI corrects
    it additively, ``alpha'_t = base_t(alpha) + delta_t``, ``delta_{t+1} = delta_t + gamma
    (alpha - I_t)``; the bound above holds for delta whatever the base maps are (delta stays in
    [-1 - gamma, 1 + gamma], so the bound's numerator is 1 + gamma). Without ``refit`` it is
    Gibbs and Candes' ACI from alpha'_1 = alpha. Samples without labelled cells change nothing.
    """
    if gamma <= 0:
        raise ValueError(f"gamma must be > 0, got {gamma}")
    t = np.asarray(targets, np.float64)
    n_known = np.atleast_1d(np.asarray(n_known, np.float64))
    below = np.atleast_2d(below)
    delta = np.zeros_like(t)
    used, implied = np.empty((n_known.size, t.size)), np.empty((n_known.size, t.size))
    for i in range(n_known.size):
        seen = n_known[:i] > 0
        base = t
        if refit and seen.any():
            base = np.asarray(fit_calibration(alphas, below[:i][seen], n_known[:i][seen])(t))
        used[i] = base + delta
        implied[i] = implied_at(np.clip(used[i], 0.0, 1.0)[None], alphas, below[i : i + 1],
                                n_known[i : i + 1])[0]  # fmt: skip
        if n_known[i] > 0:
            delta = delta + gamma * (t - implied[i])
    return used, implied


def running_mean(values: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Cumulative mean over the first axis (weights per row, e.g. labelled cells: pooled)."""
    w = np.ones(len(values)) if weights is None else np.asarray(weights, np.float64)
    w = w.reshape(-1, *([1] * (np.ndim(values) - 1)))
    return np.cumsum(values * w, axis=0) / np.maximum(np.cumsum(w, axis=0), 1e-12)
