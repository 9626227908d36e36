"""Writing a costmap: its npz (``RiskCostmap.arrays``) and its PNG, after checking that every
cost map is finite and in [0, 1] on the known cells (else no file), each file atomically
(``riskcvar.io.files``). The npz is stored uncompressed by default: deflating a 400 x 400
costmap's maps took longer than mapping the cloud, and a stream writes one per scan;
``compress=True`` (``--compress``) trades that time for about a third less disk."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from riskcvar.checks import check_costmap
from riskcvar.deploy.result import RiskCostmap
from riskcvar.io.files import atomic_path


def check_alphas(alphas: Sequence[float | str]) -> None:
    """Refuse an alpha given twice: its files (and output topics) would collide."""
    if len(set(map(str, alphas))) < len(alphas):
        raise ValueError(f"--alpha {' '.join(map(str, alphas))}: an alpha is given twice")


def npz_names(name: str, alphas: Sequence[float | str]) -> list[str]:
    """The npz file of each alpha: ``NAME.npz`` for one, ``NAME_a<alpha>.npz`` for several."""
    check_alphas(alphas)
    return [f"{name}.npz"] if len(alphas) == 1 else [f"{name}_a{a}.npz" for a in alphas]


def save(
    result: RiskCostmap, npz: str | Path, png: str | Path | None = None, *, compress: bool = False
) -> None:
    """Write the costmap's npz (``RiskCostmap.arrays``; deflated with ``compress``) and
    (``png``) its figure (``riskcvar.deploy.figure``), after checking every cost map is finite
    and in [0, 1] on the known cells (else no file)."""
    npz = Path(npz)
    arrays = result.arrays()
    check_costmap(arrays, result.known, target=f"{npz} (model {result.model})")
    with atomic_path(npz) as tmp, open(tmp, "wb") as f:
        (np.savez_compressed if compress else np.savez)(f, **arrays)
    if png is not None:
        import matplotlib.pyplot as plt

        from riskcvar.deploy.figure import costmap_figure

        fig = costmap_figure(result)
        with atomic_path(png) as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
