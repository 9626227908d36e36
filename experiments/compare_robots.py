"""Two robots' models on one real scan: how a model trained for another robot (``+robot=husky``)
judges the same terrain as Spot's.

    python -m experiments.compare_robots spot=logs/.../last.ckpt husky=logs/.../last.ckpt \
        [--scan tests/fixtures/kitti/000000.bin] [--alpha 0.9] [-o outputs/robots]

Each model maps the scan with its own recorded mapping config and gets the handcrafted
baseline of its own recorded robot (``riskcvar.deploy.robot``; KITTI's sensor geometry), as
``riskcvar-costmap --kitti`` would. Prints, per model, the mean learned VaR / CVaR and the
share of lethal cells (cost >= ``--lethal``) on the cells known to every model, the same for
its handcrafted baseline, and where the models disagree; writes the table (``robots.csv``)
and a side-by-side figure (``robots.png``: rows = models; elevation or the CVaR difference,
handcrafted CVaR, learned VaR, learned CVaR).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from riskcvar.cost import with_kitti_sensor
from riskcvar.deploy.predictor import load_predictor
from riskcvar.deploy.result import RiskCostmap
from riskcvar.deploy.risk_maps import risk_costmap
from riskcvar.deploy.robot import baseline_cost, describe
from riskcvar.deploy.sources import SensorPose, cloud_from_file
from riskcvar.io.files import atomic_write_text, save_figure
from riskcvar.plots import RISK_CMAP

ROOT = Path(__file__).resolve().parents[1]
SCAN = ROOT / "tests" / "fixtures" / "kitti" / "000000.bin"


def costmaps(
    models: dict[str, Path], scan: Path, alpha: float
) -> tuple[dict[str, RiskCostmap], dict[str, str]]:
    """Each model's costmap of the KITTI ``scan`` at ``alpha`` with its own robot's baseline,
    and each model's robot in words."""
    cloud = cloud_from_file(scan, SensorPose.kitti()).cloud
    maps, robots = {}, {}
    for name, path in models.items():
        pred = load_predictor(path)
        cost = baseline_cost(pred)
        robots[name] = describe(cost) + ("" if pred.cost else " (unrecorded: Spot's)")
        cost = replace(cost, robot=with_kitti_sensor(cost.robot))
        maps[name] = risk_costmap(cloud, pred, alpha, cost, source=str(scan))
    return maps, robots


def table(maps: dict[str, RiskCostmap], lethal: float) -> pd.DataFrame:
    """Per model: means and lethal shares of the learned and handcrafted maps on common cells."""
    grids = {m.grid for m in maps.values()}
    if len(grids) > 1:
        raise ValueError(f"the models map onto different grids {grids}: nothing to compare")
    known = np.logical_and.reduce([m.known for m in maps.values()])
    rows = []
    for name, m in maps.items():
        row = {"model": name}
        for label, img in (("var", m.var), ("cvar", m.cvar), ("hc_mu", m.mu),
                           ("hc_cvar", m.handcrafted_cvar)):  # fmt: skip
            v = img[known]
            row[f"mean_{label}"] = float(v.mean())
            row[f"lethal_{label}"] = float((v >= lethal).mean())
        rows.append(row)
    df = pd.DataFrame(rows).set_index("model")
    df.attrs["known_cells"] = int(known.sum())
    return df


def figure(maps: dict[str, RiskCostmap], alpha: float) -> plt.Figure:
    """Rows = models: elevation (first row) or CVaR minus the first model's, handcrafted CVaR,
    learned VaR, learned CVaR."""
    names = list(maps)
    first = maps[names[0]]
    half = 0.5 * first.grid.extent
    extent = (-half, half, -half, half)
    fig, axes = plt.subplots(len(names), 4, figsize=(16.5, 3.9 * len(names)), squeeze=False)
    for i, name in enumerate(names):
        m = maps[name]
        if i == 0:
            elev = m.elevation[m.known]
            lo, hi = np.percentile(elev, [2, 98])
            lead = ("elevation (m)", m.elevation, "terrain", lo, max(hi, lo + 0.1))
        else:
            lead = (f"learned CVaR: {name} - {names[0]}", m.cvar - first.cvar, "RdBu_r", -1, 1)
        panels = [lead,
                  (f"handcrafted CVaR ({name}'s robot)", m.handcrafted_cvar, RISK_CMAP, 0, 1),
                  (f"learned VaR ({name})", m.var, RISK_CMAP, 0, 1),
                  (f"learned CVaR ({name})", m.cvar, RISK_CMAP, 0, 1)]  # fmt: skip
        for ax, (title, img, cmap, vmin, vmax) in zip(axes[i], panels, strict=True):
            shown = np.ma.masked_where(~m.known | ~np.isfinite(img), img)
            im = ax.imshow(shown, origin="lower", cmap=cmap, vmin=vmin, vmax=vmax,
                           extent=extent, interpolation="nearest")  # fmt: skip
            ax.set_facecolor("0.6")
            ax.plot(0.0, 0.0, marker=">", color="tab:blue", ms=7, mec="k", mew=0.6)
            ax.set_title(title, fontsize=9)
            ax.tick_params(labelsize=7)
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.03).ax.tick_params(labelsize=7)
    fig.suptitle(f"{Path(first.source).name}: alpha = {alpha}, each model's own robot", fontsize=10)
    fig.tight_layout()
    return fig


def _model_arg(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=MODEL_FILE, got {text!r}")
    return name, Path(path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="+", type=_model_arg, help="NAME=model.ckpt|.onnx, 2 or more")
    p.add_argument("--scan", type=Path, default=SCAN, help="a KITTI .bin scan")
    p.add_argument("--alpha", type=float, default=0.9)
    p.add_argument("--lethal", type=float, default=0.9, help="a cell costing this much is lethal")
    p.add_argument("-o", "--out", type=Path, default=Path("outputs/robots"))
    args = p.parse_args(argv)
    if len(args.models) < 2:
        p.error("give at least two models")
    maps, robots = costmaps(dict(args.models), args.scan, args.alpha)
    df = table(maps, args.lethal)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "robots.csv", df.to_csv())
    fig = figure(maps, args.alpha)
    save_figure(fig, args.out / "robots.png", dpi=100)
    plt.close(fig)
    print(f"{args.scan.name}, alpha {args.alpha}, {df.attrs['known_cells']} cells known to all, "
          f"lethal = cost >= {args.lethal}:")  # fmt: skip
    print(df.to_markdown(floatfmt=".3f"))
    for name, robot in robots.items():
        print(f"  {name}: {robot}")
    print(f"wrote {args.out / 'robots.csv'} and {args.out / 'robots.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
