"""The picture of one deployed costmap: elevation, the handcrafted baseline and the learned
VaR / CVaR in the paper's risk colours (white <= 0.1, yellow to red, black > 0.9), unknown
cells grey, the robot at the centre (x to the right, y up, metres)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from riskcvar.deploy.result import RiskCostmap
from riskcvar.plots import RISK_CMAP


def costmap_figure(result: RiskCostmap, title: str = "") -> plt.Figure:
    """Panels: elevation, handcrafted mu and CVaR (when computed), learned VaR and CVaR, and
    the alpha image when it is not constant."""
    unknown = ~result.known
    panels: list[tuple[str, np.ndarray, object, float, float]] = []
    elev = result.elevation[result.known]
    lo, hi = np.percentile(elev, [2, 98]) if elev.size else (0.0, 1.0)
    panels.append(
        ("elevation (m)", result.elevation, "terrain", float(lo), float(max(hi, lo + 0.1)))
    )
    if result.mu is not None:
        panels.append(("handcrafted cost μ", result.mu, RISK_CMAP, 0.0, 1.0))
        panels.append(("handcrafted CVaR (Gaussian)", result.handcrafted_cvar, RISK_CMAP, 0.0, 1.0))
    panels.append(("learned VaR", result.var, RISK_CMAP, 0.0, 1.0))
    panels.append(("learned CVaR", result.cvar, RISK_CMAP, 0.0, 1.0))
    if result.alpha_spec == "radial":
        panels.append(("α (radial)", result.alpha, "viridis", 0.0, 1.0))
    half = 0.5 * result.grid.extent
    extent = (-half, half, -half, half)
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.7 * rows), squeeze=False)
    for ax in axes.flat[len(panels) :]:
        ax.axis("off")
    for ax, (name, img, cmap, vmin, vmax) in zip(axes.flat, panels, strict=False):
        hide = ~np.isfinite(img) if name.startswith("α") else unknown | ~np.isfinite(img)
        shown = np.ma.masked_where(hide, img)
        im = ax.imshow(
            shown,
            origin="lower",
            cmap=cmap,
            vmin=vmin,
            vmax=vmax,
            extent=extent,
            interpolation="nearest",
        )
        ax.set_facecolor("0.6")
        ax.plot(0.0, 0.0, marker=">", color="tab:blue", ms=7, mec="k", mew=0.6)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("x (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03).ax.tick_params(labelsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("y (m)", fontsize=8)
    a = (
        "radial (1 at the robot, 0 at the edge)"
        if result.alpha_spec == "radial"
        else (f"α = {result.alpha_spec}")
    )
    fig.suptitle(title or f"{result.source}: {a}, known {result.known.mean():.0%}", fontsize=10)
    fig.tight_layout()
    return fig
