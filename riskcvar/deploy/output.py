"""Writing a costmap: its npz (``RiskCostmap.arrays``) and its PNG, after checking that every
cost map is finite and in [0, 1] on the known cells (else no file)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from riskcvar.checks import check_costmap
from riskcvar.deploy.result import RiskCostmap
from riskcvar.io.files import atomic_path


def save(result: RiskCostmap, npz: str | Path, png: str | Path | None = None) -> None:
    """Write the costmap's npz (``RiskCostmap.arrays``) and (``png``) its figure
    (``riskcvar.deploy.figure``), after checking every cost map is finite and in [0, 1] on the
    known cells (else no file)."""
    npz = Path(npz)
    check_costmap(result.arrays(), result.known, target=f"{npz} (model {result.model})")
    npz.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(npz) as tmp:
        np.savez_compressed(tmp, **result.arrays())
    if png is not None:
        import matplotlib.pyplot as plt

        from riskcvar.deploy.figure import costmap_figure

        fig = costmap_figure(result)
        with atomic_path(png) as tmp:
            fig.savefig(tmp, dpi=110)
        plt.close(fig)
