"""Every mapping and cost stage of one real KITTI scan, as pictures.

    python -m experiments.figure_kitti [--scan tests/fixtures/kitti/000000.bin] [--out DIR]

writes ``segmentation.png`` (points by class, top and side views), ``elevation.png`` (mean,
std, fused point count), ``features.png`` (the 10 network input channels), ``voxels.png``
(occupancy per height layer) and ``cost.png`` (the five components, mu, sigma and the
Gaussian CVaR_0.9). The Velodyne sits 1.73 m above the road: the robot frame lifts z by that.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from riskcvar.channels import FEATURE_CHANNELS
from riskcvar.cost import COMPONENTS, CostConfig, costmap, with_kitti_sensor
from riskcvar.grid import GridSpec
from riskcvar.io.files import save_figure
from riskcvar.io.pointcloud import to_robot_frame
from riskcvar.io.readers import KITTI_SENSOR_HEIGHT, read_points
from riskcvar.mapping import CLASS_NAMES, MappingConfig, build_map

CLASS_COLOURS = ("#4daf4a", "#e41a1c", "#377eb8")


def _imshow(ax, img, grid: GridSpec, title: str, **kw):
    half = grid.extent / 2
    im = ax.imshow(img, origin="lower", extent=(-half, half, -half, half), **kw)
    ax.set_title(title, fontsize=9)
    ax.plot(0, 0, "k^", ms=5)
    ax.tick_params(labelsize=7)
    plt.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    return im


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scan", type=Path, default=Path("tests/fixtures/kitti/000000.bin"))
    ap.add_argument("--out", type=Path, default=Path("outputs/kitti"))
    ap.add_argument("--size", type=int, default=400)
    ap.add_argument("--resolution", type=float, default=0.1)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    grid = GridSpec(args.size, args.resolution)
    mcfg = MappingConfig(grid=grid)
    robot = with_kitti_sensor()
    ccfg = CostConfig(robot=robot)
    cloud = to_robot_frame(read_points(args.scan), base_height=KITTI_SENSOR_HEIGHT)
    maps = build_map(cloud, mcfg)
    cost = costmap(maps.elevation, maps.obstacles, ccfg)
    half = grid.extent / 2
    name = args.scan.name

    fig, axes = plt.subplots(1, 2, figsize=(16, 7.5), gridspec_kw={"width_ratios": [1, 1.3]})
    xyz, labels = maps.cloud.xyz, maps.labels
    for k, (cls, colour) in enumerate(zip(CLASS_NAMES, CLASS_COLOURS, strict=True)):
        sel = labels == k
        axes[0].scatter(xyz[sel, 0], xyz[sel, 1], s=0.15, c=colour, label=f"{cls} ({sel.sum()})")
        axes[1].scatter(xyz[sel, 0], xyz[sel, 2], s=0.15, c=colour)
    axes[0].set(
        xlim=(-half, half),
        ylim=(-half, half),
        aspect="equal",
        xlabel="x (m)",
        ylabel="y (m)",
        title=f"{name}: segmentation, top view",
    )
    axes[0].legend(markerscale=20, loc="upper right", fontsize=8)
    axes[1].set(
        xlim=(-half, half),
        ylim=(-1.5, 4),
        xlabel="x (m)",
        ylabel="z (m)",
        title="side view (z = 0 at the road under the car)",
    )
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, args.out / "segmentation.png", dpi=110)
    plt.close(fig)

    ev = maps.elevation
    fig, axes = plt.subplots(1, 3, figsize=(18, 5.5))
    _imshow(axes[0], ev.mean, grid, "elevation mean (m)", cmap="terrain")
    _imshow(axes[1], np.sqrt(ev.var), grid, "elevation std (m)", cmap="magma")
    _imshow(
        axes[2],
        np.log1p(ev.count.astype(float)),
        grid,
        "log(1 + fused ground points)",
        cmap="viridis",
    )
    fig.suptitle(
        f"{name}: probabilistic 2.5-D elevation map, {grid.size} x {grid.size} at "
        f"{grid.resolution} m"
    )
    fig.tight_layout()
    save_figure(fig, args.out / "elevation.png", dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(2, 5, figsize=(24, 9))
    for ax, ch, img in zip(axes.ravel(), FEATURE_CHANNELS, maps.features, strict=True):
        shown = np.log1p(img) if ch in ("n_points", "obstacle") or ch.startswith("hbin") else img
        label = f"log1p({ch})" if shown is not img else ch
        _imshow(ax, shown, grid, label, cmap="viridis")
    fig.suptitle(f"{name}: the 10 network input channels (raw units; unknown cells 0)")
    fig.tight_layout()
    save_figure(fig, args.out / "features.png", dpi=90)
    plt.close(fig)

    spec = mcfg.voxels
    vox = maps.voxels[spec.n_layers :] if spec.occupancy else maps.voxels
    fig, axes = plt.subplots(2, (spec.n_layers + 1) // 2, figsize=(4 * spec.n_layers // 2, 8))
    for k, ax in enumerate(axes.ravel()[: spec.n_layers]):
        lo = spec.z_min + k * spec.voxel_size
        _imshow(
            ax,
            np.log1p(vox[k]),
            grid,
            f"z {lo:.1f}..{lo + spec.voxel_size:.1f} m",
            cmap="viridis",
            vmin=0,
            vmax=max(1.0, float(np.log1p(vox[k]).max())),
        )
    fig.suptitle(f"{name}: voxel grid log(1 + points) per {spec.voxel_size} m layer")
    fig.tight_layout()
    save_figure(fig, args.out / "voxels.png", dpi=80)
    plt.close(fig)

    fig, axes = plt.subplots(2, 4, figsize=(22, 10))
    panels = [(c, cost.components[c], (0, 1), "RdYlGn_r") for c in COMPONENTS]
    panels += [
        ("mu", cost.mu, (0, 1), "RdYlGn_r"),
        ("sigma", cost.sigma, None, "magma"),
        ("Gaussian CVaR 0.9", np.clip(cost.cvar(0.9), 0, 1), (0, 1), "RdYlGn_r"),
    ]
    for ax, (title, img, lim, cmap) in zip(axes.ravel(), panels, strict=True):
        kw = {"vmin": lim[0], "vmax": lim[1]} if lim else {}
        _imshow(ax, img, grid, title, cmap=cmap, **kw)
    fig.suptitle(f"{name}: handcrafted cost (0 safe .. 1 lethal; white = unknown)")
    fig.tight_layout()
    save_figure(fig, args.out / "cost.png", dpi=90)
    plt.close(fig)
    print(f"wrote {', '.join(sorted(p.name for p in args.out.glob('*.png')))} to {args.out}")


if __name__ == "__main__":
    main()
