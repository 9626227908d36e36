"""Reproduce the paper's Figure toy_cvar and quantify the bias of its L1 CVaR fit.

Trains the 3-layer MLP twice (CVaR residual fit ``l1``, the paper's, and ``mean``, unbiased)
and writes to ``--out`` (default ``outputs/toy_1d``):

* ``toy_cvar.png``: samples with learned VaR (solid) and CVaR (dotted) for several alpha, the
  exact values thin grey; below, the PDFs at a few x with learned VaR/CVaR at alpha = 0.9.
* ``toy_table.csv`` / ``toy_table.md``: per alpha and fit, implied alpha and the mean absolute
  VaR and CVaR errors against the exact values.

Usage: ``python -m experiments.toy_1d [--steps 3000] [--out DIR]`` (about 30 s on 2 cores).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from riskcvar import toy
from riskcvar.io.files import atomic_write_text, save_figure

TABLE_ALPHAS = np.array([0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95])
PLOT_ALPHAS = (0.1, 0.5, 0.9)
PDF_XS = (-2.0, 0.0, 2.0)
FITS = ("l1", "mean")


def plot(models: dict[str, toy.RiskMLP], path: Path) -> None:
    rng = np.random.default_rng(2)
    xs = rng.uniform(*toy.X_RANGE, size=4000)
    ys = toy.sample(xs, rng)
    grid = np.linspace(*toy.X_RANGE, 300)
    colors = dict(zip(PLOT_ALPHAS, ("tab:blue", "tab:green", "tab:red"), strict=True))
    fig, axes = plt.subplots(
        2,
        len(models),
        figsize=(6 * len(models), 8.5),
        gridspec_kw={"height_ratios": [1.3, 1]},
        squeeze=False,
    )
    for col, (fit, model) in enumerate(models.items()):
        ax = axes[0, col]
        ax.scatter(xs, ys, s=2, c="0.6", alpha=0.4, lw=0)
        for a in PLOT_ALPHAS:
            var, cvar = toy.predict(model, grid, a)
            ax.plot(grid, var, "-", c=colors[a], lw=2, label=f"VaR α={a}")
            ax.plot(grid, cvar, ":", c=colors[a], lw=2.5, label=f"CVaR α={a}")
            ax.plot(grid, toy.exact_var(grid, a), "-", c="k", lw=0.7)
            ax.plot(grid, toy.exact_cvar(grid, a), "--", c="k", lw=0.7)
        ax.set(
            title=f"CVaR fit '{fit}'  (thin black: exact VaR solid, CVaR dashed)",
            xlabel="x",
            ylabel="y",
        )
        ax.legend(fontsize=7, ncol=3, loc="upper left")
        ax = axes[1, col]
        y = np.linspace(ys.min() - 0.5, ys.max() + 0.8, 400)
        for i, x0 in enumerate(PDF_XS):
            c = f"C{i}"
            ax.plot(y, toy.pdf(x0, y), c=c, label=f"x={x0:g}")
            var, cvar = toy.predict(model, np.array([x0]), 0.9)
            ax.axvline(var[0], c=c, ls="-", lw=1.5)
            ax.axvline(cvar[0], c=c, ls=":", lw=2)
            ax.plot(toy.exact_var(np.array([x0]), 0.9), [0], "|", c="k", ms=14)
            ax.plot(toy.exact_cvar(np.array([x0]), 0.9), [0], "x", c="k", ms=7)
        ax.set(
            title="PDF of y|x; learned VaR (solid), CVaR (dotted) at α=0.9;\n"
            "exact VaR | and CVaR x on the axis",
            xlabel="y",
        )
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> pd.DataFrame:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("outputs/toy_1d"))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    models, rows = {}, []
    for fit in FITS:
        models[fit] = toy.train(toy.ToyConfig(fit=fit, steps=args.steps, seed=args.seed))
        rows += [{"fit": fit, **r} for r in toy.evaluate(models[fit], TABLE_ALPHAS)]
    table = pd.DataFrame(rows)
    wide = table.pivot(index="alpha", columns="fit")
    wide.columns = [f"{m}[{f}]" for m, f in wide.columns]
    atomic_write_text(args.out / "toy_table.csv", wide.to_csv(float_format="%.4f"))
    atomic_write_text(args.out / "toy_table.md", wide.to_markdown(floatfmt=".4f") + "\n")
    plot(models, args.out / "toy_cvar.png")
    print(wide.to_markdown(floatfmt=".4f"))
    print(f"wrote {args.out / 'toy_cvar.png'}, {args.out / 'toy_table.csv'}, toy_table.md")
    return table


if __name__ == "__main__":
    main()
