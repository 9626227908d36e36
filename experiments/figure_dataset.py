"""The paper's Figure dataset for the six simulated environments (PNG).

Columns: SA, SO, LM, LC, TA, TB. Rows: a top view of the world with the robot's traverse and
the sample's 40 m window; the elevation map with the non-ground points; the handcrafted risk
map (white <= 0.1, yellow to red, black > 0.9; grey: unknown); the spread (max - min) of the
K label draws.

    python -m experiments.figure_dataset                      # default data=small settings
    python -m experiments.figure_dataset --root data/small    # a generated dataset's samples

With ``--root`` the sample is rebuilt from the dataset's config and seeds, and its labels are
checked against the stored file (the generator is deterministic).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LightSource, ListedColormap

from riskcvar.data.generate import (
    DataConfig,
    Task,
    WorldContext,
    build_sample,
    data_config,
    sample_time,
)
from riskcvar.data.store import Dataset, load_sample
from riskcvar.io.files import save_figure
from riskcvar.mapping import GROUND
from riskcvar.sim.environments import ENVIRONMENTS


def risk_cmap() -> ListedColormap:
    """White up to 0.1, yellow to red up to 0.9, black above: the paper's risk colours."""
    n = 256
    x = np.linspace(0, 1, n)
    ramp = plt.get_cmap("YlOrRd")(np.clip((x - 0.1) / 0.8, 0, 1) * 0.85 + 0.15)
    ramp[x <= 0.1] = (1, 1, 1, 1)
    ramp[x > 0.9] = (0, 0, 0, 1)
    cmap = ListedColormap(ramp)
    cmap.set_bad((0.75, 0.75, 0.75, 1))
    return cmap


def pick(cfg: DataConfig, root: Path | None, local: int) -> list[tuple[Task, dict | None]]:
    """One sample per environment: from the dataset's manifest, or the default layout."""
    out = []
    ds = Dataset(root) if root else None
    for env in ENVIRONMENTS:
        if not cfg.environments.get(env):
            continue
        if ds is None:
            out.append((Task(env, 0, 1000 * cfg.seed, local, local), None))
            continue
        rows = ds.manifest[(ds.manifest.environment == env) & (ds.manifest.world == 0)]
        row = rows.iloc[min(local, len(rows) - 1)]
        task = Task(env, 0, int(row.world_seed), int(row["sample"]), int(row["sample"]))
        out.append((task, load_sample(root, row)))
    return out


def draw(cfg: DataConfig, picks: list, out: Path) -> None:
    n = len(picks)
    fig, axes = plt.subplots(4, n, figsize=(3.2 * n, 13), squeeze=False)
    cmap = risk_cmap()
    grid = cfg.grid
    half = 0.5 * grid.extent
    ext = (-half, half, -half, half)
    for c, (task, stored) in enumerate(picks):
        ctx = WorldContext.build(cfg, task.env, task.world_seed, nthreads=0)
        s = build_sample(cfg, ctx, task, keep_cloud=True)
        if stored is not None and not np.array_equal(
            stored["labels"], s["labels"].astype(np.float16), equal_nan=True
        ):
            raise RuntimeError(f"{task.env}: the rebuilt sample differs from the stored one")
        w, tr = ctx.world, ctx.trajectory
        r = w.raster
        wext = (r.x0, r.x0 + r.size_m[0], r.y0, r.y0 + r.size_m[1])
        top = np.where(w.free, w.ground, np.nan)
        shade = LightSource(315, 45).hillshade(
            np.where(w.free, w.ground, np.nanmax(top)), dx=r.resolution, dy=r.resolution,
            vert_exag=2,
        )  # fmt: skip
        ax = axes[0, c]
        ax.imshow(np.where(w.free, shade, 0.15), origin="lower", extent=wext, cmap="gray",
                  vmin=0, vmax=1)  # fmt: skip
        wet = np.isfinite(w.water)
        if wet.any():
            ax.imshow(np.where(wet, 1.0, np.nan), origin="lower", extent=wext, cmap="Blues",
                      vmin=0, vmax=1.2)  # fmt: skip
        t_end = sample_time(cfg, min(cfg.samples_per_world, cfg.environments[task.env]))
        seen = tr.t <= t_end
        ax.plot(tr.xy[seen, 0], tr.xy[seen, 1], "c-", lw=0.8)
        m = s["map_frame"]
        corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half],
                            [-half, -half]])  # fmt: skip
        wc = corners @ m[:2, :2].T + m[:2, 3]
        ax.plot(wc[:, 0], wc[:, 1], "m-", lw=1)
        ax.plot(*m[:2, 3], "m^", ms=6)
        ax.set_title(f"{task.env}: {ENVIRONMENTS[task.env][0]}\nworld {task.world_seed}",
                     fontsize=9)  # fmt: skip
        ax.set_aspect("equal")
        known = s["known"]
        elev = np.where(known, s["features"][0], np.nan)
        ax = axes[1, c]
        im = ax.imshow(elev, origin="lower", extent=ext, cmap="terrain",
                       vmin=np.nanpercentile(elev, 2), vmax=np.nanpercentile(elev, 98))  # fmt: skip
        xyz, lab = s["cloud"], s["cloud_labels"]
        rng = np.random.default_rng(0)
        obst = np.flatnonzero(lab != GROUND)
        obst = obst[rng.random(len(obst)) < min(1.0, 6000 / max(len(obst), 1))]
        ax.scatter(xyz[obst, 0], xyz[obst, 1], s=0.2, c="k", alpha=0.5, lw=0)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="elevation (m)")
        ax = axes[2, c]
        ax.imshow(np.where(known, s["mu"], np.nan), origin="lower", extent=ext, cmap=cmap,
                  vmin=0, vmax=1, interpolation="nearest")  # fmt: skip
        ax.set_title(f"handcrafted risk, mean {np.nanmean(s['mu'][known]):.2f}", fontsize=9)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            spread = np.nanmax(s["labels"], 0) - np.nanmin(s["labels"], 0)
        spread = np.where(known, spread, np.nan)
        ax = axes[3, c]
        magma = plt.get_cmap("magma").copy()
        magma.set_bad((0.75, 0.75, 0.75, 1))
        im = ax.imshow(spread, origin="lower", extent=ext, cmap=magma, vmin=0, vmax=1,
                       interpolation="nearest")  # fmt: skip
        share = np.mean(np.nan_to_num(spread[known]) > 0.05)
        ax.set_title(f"spread of K={cfg.label_draws} draws: {share:.0%} > 0.05", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02, label="max - min")
        for ax in axes[1:, c]:
            ax.plot(0, 0, "c^", ms=5)
            ax.set_xlim(-half, half)
            ax.set_ylim(-half, half)
    for ax, name in zip(axes[:, 0], ("world, traverse", "elevation + points", "risk",
                                     "label spread"), strict=True):  # fmt: skip
        ax.set_ylabel(name)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out, dpi=110)
    print(f"wrote {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=None, help="a generated dataset")
    ap.add_argument("--sample", type=int, default=10, help="which sample of world 0")
    ap.add_argument("--out", type=Path, default=Path("outputs/figure_dataset.png"))
    args = ap.parse_args()
    cfg = data_config(Dataset(args.root).config) if args.root else DataConfig()
    draw(cfg, pick(cfg, args.root, args.sample), args.out)


if __name__ == "__main__":
    main()
