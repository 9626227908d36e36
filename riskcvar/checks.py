"""What leaves the map is a cost: ``check_costmap`` runs before a costmap is written, and
``cost_problems`` wherever one is computed: every VaR, CVaR, mu and sigma on a known cell
must be finite and in [0, 1] (costs are in [0, 1], so anything else is a broken model or
pipeline), or no file. What enters it is checked by ``riskcvar.io.bounds``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np

log = logging.getLogger("riskcvar.deploy")
#: The maps ``check_costmap`` checks, when present: all are costs or their spread in [0, 1].
COST_MAPS = ("var", "cvar", "mu", "sigma", "handcrafted_var", "handcrafted_cvar", "model_var",
             "model_cvar", "fallback_weight")  # fmt: skip


def cost_problems(maps: Mapping[str, np.ndarray], known: np.ndarray) -> list[str]:
    """What is wrong with cost maps (each (H, W)) on the ``known`` cells: values not finite or
    outside [0, 1], and values on unknown cells (which must be NaN). Empty: nothing. One pass
    of whole-grid comparisons per map (a stream checks every costmap it writes); the counts
    of a bad map are worked out only when there is one."""
    known = np.asarray(known, bool)
    problems = []
    for name, values in maps.items():
        values = np.asarray(values)
        with np.errstate(invalid="ignore"):
            good = (values >= 0) & (values <= 1)  # False for NaN
        # every known cell a cost, every unknown one NaN
        if not (np.array_equal(good, known) and np.array_equal(np.isnan(values), ~known)):
            problems += _describe(name, values, known)
    return problems


def _describe(name: str, values: np.ndarray, known: np.ndarray) -> list[str]:
    """A bad map's problems in words."""
    out = []
    on = values[known]
    finite = np.isfinite(on)
    n_nonfinite = int(on.size - np.count_nonzero(finite))
    good = on[finite] if n_nonfinite else on
    n_out = int(np.count_nonzero((good < 0) | (good > 1)))
    if n_nonfinite or n_out:
        span = f", range {good.min():.3g}..{good.max():.3g}" if good.size else ""
        out.append(f"{name}: {n_nonfinite} non-finite and {n_out} outside [0, 1] of "
                   f"{on.size} known cells{span}")  # fmt: skip
    if not np.isnan(values[~known]).all():
        out.append(f"{name}: values on unknown cells (must be NaN)")
    return out


def check_costmap(arrays: Mapping[str, np.ndarray], known: np.ndarray, *, target: str) -> None:
    """Refuse (ValueError naming ``target``) to write a costmap whose maps (``COST_MAPS``)
    are not finite and in [0, 1] on every known cell, or hold values on unknown ones."""
    maps = {name: arrays[name] for name in COST_MAPS if name in arrays}
    problems = cost_problems(maps, known)
    if problems:
        raise ValueError(f"refusing to write {target}: " + "; ".join(problems))
