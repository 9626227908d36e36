"""Stage times of the mapping and handcrafted cost pipeline, next to the paper's Table.

    python -m benchmarks.mapping [--runs 30] [--out outputs/bench_mapping]

Inputs: a synthetic aggregated cloud (10 VLP-16-like scans, 16 beams at -15..+15 deg and 1800
columns each, cast with open3d's RaycastingScene in a 16 m wide hall with a rough floor, boxes,
walls and a 3.5 m ceiling, 0.5 m apart along the robot's path, +-3 cm range noise) and the two
real KITTI scans. Grids: 400 x 400 at 0.1 m (the paper's) and 160 x 160 at 0.25 m (the
default). Each configuration runs ``--runs`` times after one warm-up; the table gives the mean
and std in ms. Rows as in the paper's Table computation_time (ground segmentation =
preparing the cloud + segmentation; elevation mapping = ground point fusion; handcrafted
costmap = mu and sigma from the elevation map and obstacles), then what the simulator and the
models need: BEV features + voxels, one full realisation (all of it) and one label
realisation (no features, voxels or sigma). The machine is shared: timings are noisy, the std
says how much.

On the KITTI scans at 400 x 400 every round also runs the handcrafted costmap as it was before
its speed-up (tests/helpers/cost_reference.py, the reference its tests compare to) on the same
map, right beside the current one and in alternating order, so both see the same load; a
second table gives before / after / ratio of the two.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tabulate import tabulate
from tqdm import tqdm

from benchmarks.common import printed_table
from riskcvar.cost import CostConfig, costmap, with_kitti_sensor
from riskcvar.frames import pose_from_rpy
from riskcvar.grid import GridSpec
from riskcvar.io.files import atomic_path
from riskcvar.io.pointcloud import PointCloud, aggregate, to_robot_frame
from riskcvar.io.readers import KITTI_SENSOR_HEIGHT, read_points
from riskcvar.mapping import MappingConfig, build_map
from tests.helpers import cost_reference

PAPER_MS = {  # Table computation_time: (mean, std) ms over N = 250 samples
    "ground segmentation": (13.97, 3.88),
    "elevation mapping": (140.19, 65.48),
    "handcrafted costmap (mu, sigma)": (241.92, 30.11),
}
VLP16_ELEVATIONS = np.radians(np.arange(-15.0, 15.1, 2.0))
VLP16_COLUMNS = 1800
SENSOR_HEIGHT = 0.6


def hall_scene(seed: int = 0):
    """open3d RaycastingScene: rough floor, boxes, walls at y = +-8 m, ceiling at 3.5 m."""
    import open3d as o3d
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    n, half = 241, 30.0
    xs = np.linspace(-half, half, n)
    bumps = ndimage.gaussian_filter(rng.normal(size=(n, n)), 3.0)
    height = 0.04 * bumps / bumps.std()
    X, Y = np.meshgrid(xs, xs)
    verts = np.column_stack([X.ravel(), Y.ravel(), height.ravel()])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1))
    a = (j * n + i).ravel()
    tris = np.concatenate(
        [np.column_stack([a, a + 1, a + n]), np.column_stack([a + 1, a + n + 1, a + n])]
    )
    floor = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(tris)
    )
    meshes = [floor]

    def add_box(x, y, sx, sy, sz, z=0.0):
        box = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
        box.translate((x - sx / 2, y - sy / 2, z))
        meshes.append(box)

    for _ in range(25):
        add_box(
            rng.uniform(-14, 18),
            rng.uniform(-6.5, 6.5),
            *rng.uniform(0.3, 1.5, 2),
            rng.uniform(0.15, 1.2),
        )
    add_box(2.0, 8.25, 60.0, 0.5, 4.0)  # walls
    add_box(2.0, -8.25, 60.0, 0.5, 4.0)
    add_box(2.0, 0.0, 60.0, 17.0, 0.3, z=3.5)  # ceiling
    scene = o3d.t.geometry.RaycastingScene()
    for mesh in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def vlp16_scan(scene, pose: np.ndarray, rng: np.random.Generator) -> PointCloud:
    """One VLP-16 scan (sensor frame) from ``pose`` (world_T_sensor), +-3 cm range noise."""
    import open3d as o3d

    az = np.linspace(-np.pi, np.pi, VLP16_COLUMNS, endpoint=False)
    el, az = np.meshgrid(VLP16_ELEVATIONS, az)
    dirs = np.column_stack(
        [
            np.cos(el.ravel()) * np.cos(az.ravel()),
            np.cos(el.ravel()) * np.sin(az.ravel()),
            np.sin(el.ravel()),
        ]
    )
    world = dirs @ pose[:3, :3].T
    rays = np.column_stack([np.broadcast_to(pose[:3, 3], world.shape), world])
    t = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy()
    hit = np.isfinite(t) & (t < 100.0)
    r = t[hit] + rng.normal(0.0, 0.03, hit.sum())
    return PointCloud(dirs[hit] * r[:, None], intensity=rng.uniform(0, 1, hit.sum()))


def synthetic_cloud(n_scans: int = 10, seed: int = 0) -> PointCloud:
    """``n_scans`` VLP-16 scans 0.5 m apart along x, aggregated at the last one's robot frame."""
    scene = hall_scene(seed)
    rng = np.random.default_rng(seed + 1)
    poses, scans, times = [], [], []
    for k in range(n_scans):
        x = -0.5 * (n_scans - 1 - k)
        rpy = (rng.normal(0, 0.01), rng.normal(0, 0.01), rng.normal(0, 0.02))
        pose = pose_from_rpy((x, 0.0, SENSOR_HEIGHT), rpy)
        poses.append(pose)
        scans.append(vlp16_scan(scene, pose, rng))
        times.append(0.5 * k)
    return aggregate(scans, poses, poses[-1], times, base_height=SENSOR_HEIGHT)


def _now() -> np.ndarray:
    return np.array([time.perf_counter(), time.process_time()])


HANDCRAFTED = "handcrafted costmap (mu, sigma)"
BEFORE = "handcrafted costmap before (pre-speed-up reference)"


def time_runs(
    cloud: PointCloud,
    mcfg: MappingConfig,
    ccfg: CostConfig,
    runs: int,
    label: str,
    reference: bool = False,
):
    """Per-stage (wall, CPU) times in ms of ``runs`` repetitions (after a warm-up): two frames,
    rows = runs, columns = stages. ``reference``: each round also times the pre-speed-up
    handcrafted costmap on the same map (column ``BEFORE``), before the current one in even
    rounds and after it in odd ones."""
    wall, cpu = [], []
    for k in tqdm(range(runs + 1), desc=label, leave=False):
        st: dict[str, float] = {}
        t0 = _now()
        maps = build_map(cloud, mcfg, timings=st)
        t1 = _now()
        before = _time_reference(maps, ccfg) if reference and k % 2 == 0 else None
        t1_cost = _now()
        costmap(maps.elevation, maps.obstacles, ccfg)
        t2 = _now()
        if reference and k % 2 == 1:
            before = _time_reference(maps, ccfg)
        t2_label = _now()
        maps = build_map(cloud, mcfg, features=False, voxels=False)
        costmap(maps.elevation, maps.obstacles, ccfg, with_sigma=False)
        t3 = _now()
        if k == 0:
            continue
        for out, sfx, i in ((wall, "", 0), (cpu, "_cpu", 1)):
            handcrafted = t2[i] - t1_cost[i]
            row = {
                "ground segmentation": st["prepare" + sfx] + st["segmentation" + sfx],
                "elevation mapping": st["elevation" + sfx],
                HANDCRAFTED: handcrafted,
                "BEV features + voxels": st["features" + sfx] + st["voxels" + sfx],
                "full realisation (map + features + voxels + mu, sigma)": (
                    t1[i] - t0[i] + handcrafted
                ),
                "label realisation (map + mu only)": t3[i] - t2_label[i],
            }
            if before is not None:
                row[BEFORE] = before[i]
            out.append(row)
    return pd.DataFrame(wall) * 1e3, pd.DataFrame(cpu) * 1e3


def _time_reference(maps, ccfg: CostConfig) -> np.ndarray:
    """(wall, CPU) seconds of the pre-speed-up handcrafted costmap of ``maps``."""
    t = _now()
    cost_reference.costmap(maps.elevation, maps.obstacles, ccfg)
    return _now() - t


def _before_after(label: str, wall: pd.DataFrame, cpu: pd.DataFrame) -> list:
    """A row of the before / after table: mean ms of both, their ratio, wall and CPU."""
    wb, wa, cb, ca = wall[BEFORE], wall[HANDCRAFTED], cpu[BEFORE], cpu[HANDCRAFTED]
    paired = (cb / ca).median()
    return [label, wb.mean(), wa.mean(), wb.mean() / wa.mean(), cb.mean(), ca.mean(),
            cb.mean() / ca.mean(), paired]  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--out", type=Path, default=Path("outputs/bench_mapping"))
    ap.add_argument(
        "--kitti", type=Path, nargs="*", default=sorted(Path("tests/fixtures/kitti").glob("*.bin"))
    )
    args = ap.parse_args(argv)
    command = "python -m benchmarks.mapping" + (f" --runs {args.runs}" if args.runs != 30 else "")
    printed_table(args.out / "tables" / "bench-mapping.md", command, lambda: measure(args))


def measure(args: argparse.Namespace) -> None:
    """Time every case and print the tables (``main`` writes them for the docs too)."""
    print("casting 10 VLP-16 scans ...", flush=True)
    synthetic = synthetic_cloud()
    spot = CostConfig()
    kitti_robot = with_kitti_sensor()
    kitti_cost = CostConfig(robot=kitti_robot)
    cases = [("synthetic, 10 VLP-16 scans", synthetic, spot)]
    cases += [
        (
            f"KITTI {p.name}",
            to_robot_frame(read_points(p), base_height=KITTI_SENSOR_HEIGHT),
            kitti_cost,
        )
        for p in args.kitti
    ]
    grids = [GridSpec(400, 0.1), GridSpec(160, 0.25)]

    tables, summary, speedups = [], [], []
    for name, cloud, ccfg in cases:
        for grid in grids:
            if grid.size != 400 and not name.startswith("synthetic"):
                continue
            label = f"{name} @ {grid.size}x{grid.size}, {grid.resolution} m"
            reference = name.startswith("KITTI") and grid.size == 400
            mcfg = MappingConfig(grid=grid)
            wall, cpu = time_runs(cloud, mcfg, ccfg, args.runs, label, reference)
            n_in = int(np.sum(np.all(np.abs(cloud.xyz[:, :2]) < grid.extent / 2, axis=1)))
            if reference:
                speedups.append(_before_after(label, wall, cpu))
            rows = []
            for stage in wall.columns:
                if stage == BEFORE:
                    continue
                paper = PAPER_MS.get(stage, (None, None))
                w, c = wall[stage], cpu[stage]
                rows.append([stage, w.mean(), w.std(), c.mean(), c.std(), *paper])
            for stage in wall.columns:
                w, c = wall[stage], cpu[stage]
                summary.append(
                    {
                        "input": name,
                        "grid": grid.size,
                        "stage": stage,
                        "wall_mean_ms": w.mean(),
                        "wall_std_ms": w.std(),
                        "cpu_mean_ms": c.mean(),
                        "cpu_std_ms": c.std(),
                        "points": n_in,
                    }
                )
            tables.append((label, n_in, rows))

    print(
        f"\nmachine: {platform.processor() or platform.machine()}, "
        f"{len(os.sched_getaffinity(0))} cores shared with other jobs (load average "
        f"{os.getloadavg()[0]:.1f}), {args.runs} runs each; mu, sigma: wall time; CPU: this "
        "process's CPU time (steadier when the cores are shared)"
    )
    for label, n_in, rows in tables:
        print(f"\n{label}: {n_in} points in the grid")
        print(
            tabulate(
                rows,
                headers=[
                    "Computation Time",
                    "mu (ms)",
                    "sigma (ms)",
                    "CPU mu (ms)",
                    "CPU sigma (ms)",
                    "paper mu (ms)",
                    "paper sigma (ms)",
                ],
                floatfmt=".2f",
                missingval="",
                tablefmt="github",
            )
        )
    if speedups:
        print(
            "\nhandcrafted costmap (mu, sigma) before (the pre-speed-up code, "
            "tests/helpers/cost_reference.py) and after, the same maps in the same rounds; "
            "ratio: before / after of the means, and the median of the rounds' ratios"
        )
        print(
            tabulate(
                speedups,
                headers=[
                    "input",
                    "before (ms)",
                    "after (ms)",
                    "ratio",
                    "CPU before (ms)",
                    "CPU after (ms)",
                    "CPU ratio",
                    "median CPU ratio",
                ],
                floatfmt=".2f",
                tablefmt="github",
            )
        )
    with atomic_path(args.out / "timings.csv") as tmp:
        pd.DataFrame(summary).to_csv(tmp, index=False)
    print(f"\nwrote {args.out / 'timings.csv'}")


if __name__ == "__main__":
    main()
