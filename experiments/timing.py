"""The paper's Table computation_time, measured on this machine.

    python experiments/timing.py [--n 250] [--clouds 6] [--checkpoint model.ckpt] [--kitti]

Inputs (the paper's 400 x 400 grid of 0.1 m): ``--clouds`` aggregated clouds of the simulator
as ``data=paper`` makes its samples (2 s of VLP-16 scans every 2nd and the depth cameras, one
noise realisation, one sample per environment in turn), plus with ``--kitti`` the two real KITTI
scans; the N samples cycle through them. For each sample, one after the other on the same
cores, so slow spells of a shared machine hit every stage alike:

* ground segmentation and elevation mapping: ``build_map``'s own stage timings (preparing the
  cloud + segmentation; ground fusion);
* BEV features: the learned costmap's input (the paper's table has no row for it);
* handcrafted costmap: mu and sigma (``riskcvar.cost.costmap``) and the Gaussian CVaR at alpha;
* CVaR-learning costmap: the network's forward pass on the (10, 400, 400) features, mask and
  alpha image, batch 1 -- the default PartialConv U-Net (conf/model/pconv_unet.yaml), freshly
  initialised, or the network of ``--checkpoint`` (timing does not depend on the weights) --
  in eager PyTorch and in onnxruntime (fp32, the file ``riskcvar-export`` writes).

The table gives mean and std (ms) over N beside the paper's numbers, then the ratio
handcrafted / learned (the paper's: 241.92 / 48.94 = 4.9) for each runtime.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tabulate import tabulate
from tqdm import tqdm

from riskcvar.config import to_dataclass
from riskcvar.cost import CostConfig, costmap, with_kitti_sensor
from riskcvar.data.generate import Task, WorldContext, data_config, sample_rng, sample_time
from riskcvar.data.sample import cloud_of
from riskcvar.deploy.costmap import POSE_SIGMA, alpha_image
from riskcvar.deploy.predictor import load_checkpoint
from riskcvar.mapping import MappingConfig, build_map
from riskcvar.models import ModelConfig, build_model, n_parameters
from riskcvar.models.export import export_onnx, onnx_session, run_onnx
from riskcvar.pointcloud import KITTI_SENSOR_HEIGHT, PointCloud, read_points, to_robot_frame
from riskcvar.sim.environments import ENVIRONMENTS
from riskcvar.sim.recording import realisation, record

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "conf")
#: Table computation_time of the paper: (mean, std) ms over N = 250 samples.
PAPER_MS = {
    "Ground Segmentation": (13.97, 3.88),
    "Elevation Mapping": (140.19, 65.48),
    "Handcrafted Costmap": (241.92, 30.11),
    "CVaR-Learning Costmap": (48.94, 15.36),
}
PAPER_RATIO = 241.92 / 48.94
TARGET_RATIO = 4.0
ALPHA = 0.9


def simulated_clouds(n: int) -> tuple[MappingConfig, CostConfig, list[tuple[str, PointCloud]]]:
    """``n`` aggregated clouds as data=paper's samples see them, one environment after another
    (world 0 of each, successive sample times), and data=paper's mapping and cost configs."""
    with initialize_config_dir(config_dir=CONF, version_base=None):
        cfg = data_config(compose("generate", overrides=["data=paper"]).data)
    envs = list(ENVIRONMENTS)
    clouds, worlds = [], {}
    for i in tqdm(range(n), desc="simulating clouds", leave=False):
        env, local = envs[i % len(envs)], i // len(envs)
        if env not in worlds:
            worlds[env] = WorldContext.build(cfg, env, 0)
        ctx = worlds[env]
        now = sample_time(cfg, local)
        rec = record(ctx.scene, ctx.trajectory, now, cfg.sim, ctx.groups)
        real = realisation(rec, ctx.trajectory, cfg.sim, sample_rng(cfg, Task(env, 0, 0, local, i)))
        clouds.append((f"sim {env}", cloud_of(real)))
    return cfg.mapping, cfg.cost, clouds


def network(checkpoint: Path | None) -> tuple[torch.nn.Module, str]:
    """The timed network: a checkpoint's, or the default U-Net, freshly initialised."""
    if checkpoint is not None:
        ckpt = load_checkpoint(checkpoint)
        if ckpt.net.needs_voxels:
            raise ValueError(f"{checkpoint}: the table times the PartialConv U-Net on BEV "
                             "features; this checkpoint holds a voxel model")  # fmt: skip
        return ckpt.net, f"{checkpoint} ({ckpt.model.backbone}, {ckpt.model.head} head)"
    torch.manual_seed(0)
    cfg = to_dataclass(ModelConfig, OmegaConf.load(ROOT / "conf/model/pconv_unet.yaml"))
    return build_model(cfg).eval(), "default PartialConv U-Net (conf/model/pconv_unet.yaml), " \
        "freshly initialised"  # fmt: skip


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def measure(args: argparse.Namespace) -> tuple[dict[str, list[float]], dict]:
    """Per-sample stage times (ms) of ``args.n`` samples, every stage timed per sample."""
    mapping, cost, clouds = simulated_clouds(args.clouds)
    costs = [cost] * len(clouds)
    if args.kitti:
        kitti_cost = CostConfig(robot=with_kitti_sensor(cost.robot))
        for p in sorted((ROOT / "tests/data/kitti").glob("*.bin")):
            cloud = to_robot_frame(read_points(p), base_height=KITTI_SENSOR_HEIGHT)
            clouds.append((f"KITTI {p.stem}", cloud))
            costs.append(kitti_cost)
    net, net_name = network(args.checkpoint)
    net.eval()
    grid = mapping.grid
    alpha = alpha_image(ALPHA, grid)
    alpha_t = torch.from_numpy(alpha)[None, None]
    info = {"net": net_name, "parameters": n_parameters(net), "grid": grid,
            "inputs": [name for name, _ in clouds],
            "points": [len(c) for _, c in clouds]}  # fmt: skip
    times: dict[str, list[float]] = {k: [] for k in ("Ground Segmentation", "Elevation Mapping",
        "BEV Features", "Handcrafted Costmap", "eager", "onnxruntime")}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        example = (torch.zeros(1, 10, *grid.shape), torch.ones(1, 1, *grid.shape), alpha_t)
        path = export_onnx(net, Path(tmp) / "unet.onnx", example)
        session = onnx_session(path, threads=torch.get_num_threads())
        warmup = 3
        for i in tqdm(range(args.n + warmup), desc="timing samples", leave=False):
            k = i % len(clouds)
            st: dict[str, float] = {}
            maps = build_map(clouds[k][1], mapping, POSE_SIGMA, voxels=False, timings=st)
            t0 = time.perf_counter()
            base = costmap(maps.elevation, maps.obstacles, costs[k])
            base.cvar(alpha)
            handcrafted = _ms(t0)
            features = torch.from_numpy(maps.features)[None]
            mask = torch.from_numpy(maps.elevation.known.astype(np.float32))[None, None]
            t0 = time.perf_counter()
            with torch.no_grad():
                net.var_cvar(features, mask, alpha_t)
            eager = _ms(t0)
            t0 = time.perf_counter()
            run_onnx(session, (features, mask, alpha_t))
            ort = _ms(t0)
            if i < warmup:
                continue
            times["Ground Segmentation"].append(1e3 * (st["prepare"] + st["segmentation"]))
            times["Elevation Mapping"].append(1e3 * st["elevation"])
            times["BEV Features"].append(1e3 * st["features"])
            times["Handcrafted Costmap"].append(handcrafted)
            times["eager"].append(eager)
            times["onnxruntime"].append(ort)
    return times, info


def report(times: dict[str, list[float]], info: dict, n: int) -> float:
    """Print the table and the ratios; returns the best handcrafted / learned ratio."""

    def row(name: str, key: str, paper: str | None) -> list:
        ts = times[key]
        p = PAPER_MS.get(paper or name, (None, None))
        return [name, statistics.mean(ts), statistics.stdev(ts), *p]

    rows = [
        row("Ground Segmentation", "Ground Segmentation", None),
        row("Elevation Mapping", "Elevation Mapping", None),
        row("BEV Features (learned input; not in the paper)", "BEV Features", "-"),
        row("Handcrafted Costmap (mu, sigma, CVaR)", "Handcrafted Costmap", "Handcrafted Costmap"),
        row("CVaR-Learning Costmap, eager PyTorch", "eager", "CVaR-Learning Costmap"),
        row("CVaR-Learning Costmap, onnxruntime", "onnxruntime", "CVaR-Learning Costmap"),
    ]
    g = info["grid"]
    print(f"\nmachine: {platform.processor() or platform.machine()}, "
          f"{len(os.sched_getaffinity(0))} cores (load average {os.getloadavg()[0]:.1f}), "
          f"torch {torch.__version__} with {torch.get_num_threads()} threads")  # fmt: skip
    print(f"grid {g.size} x {g.size} at {g.resolution} m; N = {n} samples cycling through "
          f"{len(info['inputs'])} clouds ({', '.join(info['inputs'])}; "
          f"{int(np.mean(info['points'])):,} points on average)")  # fmt: skip
    print(f"network: {info['net']}, {info['parameters']:,} parameters; alpha = {ALPHA}\n")
    heads = ["Computation Time", "mu (ms)", "sigma (ms)", "paper mu (ms)", "paper sigma (ms)"]
    print(tabulate(rows, headers=heads, floatfmt=".2f", missingval="", tablefmt="github"))
    hand = statistics.mean(times["Handcrafted Costmap"])
    best = 0.0
    print(f"\nhandcrafted / learned (paper: 241.92 / 48.94 = {PAPER_RATIO:.1f}; target >= "
          f"{TARGET_RATIO:g}):")  # fmt: skip
    for key in ("eager", "onnxruntime"):
        ratio = hand / statistics.mean(times[key])
        best = max(best, ratio)
        print(f"  {key:<12} {ratio:5.2f}  {'met' if ratio >= TARGET_RATIO else 'NOT met'}")
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=250, help="samples timed (default 250, the paper's)")
    p.add_argument("--clouds", type=int, default=6, help="simulated clouds cycled (default 6: "
                   "one per environment)")  # fmt: skip
    p.add_argument("--kitti", action="store_true", help="also cycle the two real KITTI scans")
    p.add_argument("--checkpoint", type=Path, help="time this checkpoint's network instead")
    args = p.parse_args(argv)
    if args.n < 2 or args.clouds < 1:
        p.error("need --n >= 2 and --clouds >= 1")
    times, info = measure(args)
    report(times, info, args.n)
    return 0


if __name__ == "__main__":
    sys.exit(main())
