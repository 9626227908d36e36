"""The paper's Table computation_time, measured on this machine.

    python -m benchmarks.timing [--n 250] [--clouds 6] [--kitti] [--checkpoint model.ckpt]
                                 [--model pconv_unet_lite] [--threads 2]

Inputs (the paper's 400 x 400 grid of 0.1 m): ``--clouds`` aggregated clouds of the simulator
as ``data=paper`` makes its samples (2 s of VLP-16 scans, every 2nd, and the depth cameras;
one noise realisation; one sample per environment in turn), plus with ``--kitti`` the two real
KITTI scans (``--clouds 0 --kitti``: those only, the clouds ``make bench-stream`` streams); the
N samples cycle through them. Every stage runs for every sample, one after
the other on the same cores, so slow spells of a shared machine hit all stages alike:

* ground segmentation and elevation mapping: ``build_map``'s own stage timings (preparing the
  cloud + segmentation; ground fusion);
* BEV features: the learned costmap's input (the paper's table has no row for it);
* handcrafted costmap: mu and sigma (``riskcvar.cost.costmap``) and the Gaussian CVaR at alpha;
* CVaR-learning costmap: the network's forward pass on the (10, 400, 400) features, mask and
  alpha image, batch 1 -- the default PartialConv U-Net (conf/train.yaml's model, or
  ``--model``) freshly initialised, or the network of ``--checkpoint`` (timing does not
  depend on the weights) -- in eager PyTorch and in onnxruntime (fp32, as ``riskcvar-export``
  writes it).

The table gives mean and std (ms) over N beside the paper's numbers, then the ratio
handcrafted / learned (the paper's: 241.92 / 48.94 = 4.9) for each runtime, and what bounds
it here: the network's FLOPs at the machine's fp32 matmul rate (a 1024^3 product, timed with
every sample).

Idle OpenMP threads sleep instead of spinning (``OMP_WAIT_POLICY=PASSIVE``, set before torch
loads; ``onnx_session`` does the same for onnxruntime): on a machine shared with other jobs,
threads spinning while they wait for a descheduled one made the eager forward pass ~15x slower.
glibc's malloc keeps freed memory for reuse (``riskcvar.deploy.runtime.keep_freed_memory``):
otherwise every eager forward pass page-faults its large maps in afresh.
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
from tabulate import tabulate
from torch.utils.flop_counter import FlopCounterMode
from tqdm import tqdm

from benchmarks.common import printed_table
from riskcvar.alpha import alpha_image
from riskcvar.channels import with_handcrafted
from riskcvar.conf_schemas import compose_config, compose_yaml, default_choice
from riskcvar.config import CONF_DIR, to_dataclass
from riskcvar.cost import CostConfig, CostMap, costmap, with_kitti_sensor
from riskcvar.data.generate import Task, WorldContext, data_config, sample_rng, sample_time
from riskcvar.data.sample import cloud_of
from riskcvar.deploy.predictor import load_checkpoint
from riskcvar.deploy.runtime import keep_freed_memory
from riskcvar.io.pointcloud import PointCloud, to_robot_frame
from riskcvar.io.readers import KITTI_SENSOR_HEIGHT, read_points
from riskcvar.mapping import MappingConfig, build_map
from riskcvar.models import CostmapNet, ModelConfig, build_model, n_parameters
from riskcvar.models.onnx import export_onnx, onnx_session, run_onnx
from riskcvar.sim.environments import ENVIRONMENTS
from riskcvar.sim.recording import realisation, record

ROOT = Path(__file__).resolve().parents[1]
#: Table computation_time of the paper: (mean, std) ms over N = 250 samples.
PAPER_MS = {
    "ground": (13.97, 3.88),
    "elevation": (140.19, 65.48),
    "handcrafted": (241.92, 30.11),
    "eager": (48.94, 15.36),
    "onnxruntime": (48.94, 15.36),
}
ROWS = {
    "ground": "Ground Segmentation",
    "elevation": "Elevation Mapping",
    "features": "BEV Features (the learned costmap's input; no row in the paper)",
    "handcrafted": "Handcrafted Costmap (mu, sigma, Gaussian CVaR)",
    "eager": "CVaR-Learning Costmap, eager PyTorch",
    "onnxruntime": "CVaR-Learning Costmap, onnxruntime",
}
PAPER_RATIO = 241.92 / 48.94
TARGET_RATIO = 4.0
ALPHA = 0.9
MATMUL_N = 1024
WARMUP = 3


def simulated_clouds(n: int) -> tuple[MappingConfig, CostConfig, list[tuple[str, PointCloud]]]:
    """``n`` aggregated clouds as data=paper's samples see them, one environment after another
    (world 0 of each, successive sample times), and data=paper's mapping and cost configs."""
    cfg = data_config(compose_config("generate", ["data=paper"]).data)
    envs = list(ENVIRONMENTS)
    clouds, worlds = [], {}
    for i in tqdm(range(n), desc="simulating clouds", leave=False):
        env, local = envs[i % len(envs)], i // len(envs)
        if env not in worlds:
            worlds[env] = WorldContext.build(cfg, env, 0)
        ctx = worlds[env]
        rec = record(ctx.scene, ctx.trajectory, sample_time(cfg, local), cfg.sim, ctx.groups)
        rng = sample_rng(cfg, Task(env, 0, 0, local, i))
        clouds.append((f"sim {env}", cloud_of(realisation(rec, ctx.trajectory, cfg.sim, rng))))
    return cfg.mapping, cfg.cost, clouds


def network(checkpoint: Path | None, model: str) -> tuple[CostmapNet, str]:
    """The timed network: a checkpoint's, or conf/model/<model>.yaml, initialised."""
    if checkpoint is not None:
        ckpt = load_checkpoint(checkpoint)
        if ckpt.net.needs_voxels:
            raise ValueError(f"{checkpoint}: a voxel model; the table times the U-Net")
        return ckpt.net, f"{checkpoint} ({ckpt.model.backbone}, {ckpt.model.head} head)"
    path = Path(model) if model.endswith(".yaml") else CONF_DIR / "model" / f"{model}.yaml"
    cfg = to_dataclass(ModelConfig, compose_yaml(path))
    if cfg.backbone != "pconv_unet":
        raise ValueError(f"{path}: the table times the PartialConv U-Net on BEV features")
    torch.manual_seed(0)
    default = " (the default)" if path.stem == default_choice("model") else ""
    return build_model(cfg).eval(), f"PartialConv U-Net {path.name}{default}, fresh weights"


def network_inputs(net: CostmapNet, features: np.ndarray, hand: CostMap) -> np.ndarray:
    """The network's input channels: the BEV features and, for a model that reads them, the
    handcrafted costmap's mu, sigma and component costs (computed in the handcrafted stage, so
    not timed again as the network's)."""
    if not net.handcrafted_inputs:
        return features
    components = hand.component_stack() if net.handcrafted_components else None
    return with_handcrafted(features, hand.mu[None], hand.sigma[None], components)


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def measure(args: argparse.Namespace) -> tuple[dict[str, list[float]], dict]:
    """Per-sample stage times (ms) of ``args.n`` samples (after ``WARMUP`` untimed ones)."""
    mapping, cost, clouds = simulated_clouds(args.clouds)
    costs = [cost] * len(clouds)
    if args.kitti:
        kitti_cost = CostConfig(robot=with_kitti_sensor(cost.robot))
        for p in sorted((ROOT / "tests" / "fixtures" / "kitti").glob("*.bin")):
            cloud = to_robot_frame(read_points(p), base_height=KITTI_SENSOR_HEIGHT)
            clouds.append((f"KITTI {p.stem}", cloud))
            costs.append(kitti_cost)
    net, name = network(args.checkpoint, args.model)
    grid = mapping.grid
    alpha = alpha_image(ALPHA, grid)
    alpha_t = torch.from_numpy(alpha)[None, None]
    channels = 10 + 2 * net.handcrafted_inputs + 5 * net.handcrafted_components
    example = (torch.zeros(1, channels, *grid.shape), torch.ones(1, 1, *grid.shape), alpha_t)
    with FlopCounterMode(display=False) as flops, torch.no_grad():
        net.var_cvar(*example)
    a, b = torch.randn(MATMUL_N, MATMUL_N), torch.randn(MATMUL_N, MATMUL_N)
    info = {
        "net": name, "parameters": n_parameters(net), "grid": grid,
        "gflop": flops.get_total_flops() / 1e9, "inputs": [n for n, _ in clouds],
        "points": int(np.mean([len(c) for _, c in clouds])),
    }  # fmt: skip
    times: dict[str, list[float]] = {k: [] for k in (*ROWS, "matmul")}
    with tempfile.TemporaryDirectory() as tmp:
        path = export_onnx(net, Path(tmp) / "unet.onnx", example)
        session = onnx_session(path, threads=torch.get_num_threads())
        for i in tqdm(range(args.n + WARMUP), desc="timing samples", leave=False):
            k = i % len(clouds)
            st: dict[str, float] = {}
            maps = build_map(clouds[k][1], mapping, voxels=False, timings=st)
            t0 = time.perf_counter()
            hand = costmap(maps.elevation, maps.obstacles, costs[k])
            hand.cvar(alpha)
            lap = {"handcrafted": _ms(t0)}
            features = torch.from_numpy(network_inputs(net, maps.features, hand))[None]
            mask = torch.from_numpy(maps.elevation.known.astype(np.float32))[None, None]
            t0 = time.perf_counter()
            with torch.no_grad():
                net.var_cvar(features, mask, alpha_t)
            lap["eager"] = _ms(t0)
            t0 = time.perf_counter()
            run_onnx(session, (features, mask, alpha_t))
            lap["onnxruntime"] = _ms(t0)
            t0 = time.perf_counter()
            torch.mm(a, b)
            lap["matmul"] = _ms(t0)
            if i < WARMUP:
                continue
            times["ground"].append(1e3 * (st["prepare"] + st["segmentation"]))
            times["elevation"].append(1e3 * st["elevation"])
            times["features"].append(1e3 * st["features"])
            for key, ms in lap.items():
                times[key].append(ms)
    return times, info


def report(times: dict[str, list[float]], info: dict, n: int) -> dict[str, float]:
    """Print the table, the ratios and their bound; returns the ratio per runtime."""
    rows = [[label, statistics.mean(times[k]), statistics.stdev(times[k]),
             *PAPER_MS.get(k, (None, None))] for k, label in ROWS.items()]  # fmt: skip
    g = info["grid"]
    print(f"\nmachine: {platform.processor() or platform.machine()}, "
          f"{len(os.sched_getaffinity(0))} cores shared with other jobs (load average "
          f"{os.getloadavg()[0]:.1f}), torch {torch.__version__}, {torch.get_num_threads()} "
          f"threads, malloc {info.get('malloc', 'as it is')}")  # fmt: skip
    print(f"grid {g.size} x {g.size} at {g.resolution} m; N = {n} samples cycling through "
          f"{len(info['inputs'])} clouds ({', '.join(info['inputs'])}), {info['points']:,} "
          "points on average")  # fmt: skip
    print(f"network: {info['net']}, {info['parameters']:,} parameters, "
          f"{info['gflop']:.2f} GFLOP per forward pass; alpha = {ALPHA}\n")  # fmt: skip
    heads = ["Computation Time", "mu (ms)", "sigma (ms)", "paper mu (ms)", "paper sigma (ms)"]
    print(tabulate(rows, headers=heads, floatfmt=".2f", missingval="", tablefmt="github"))
    hand = statistics.mean(times["handcrafted"])
    print(f"\nhandcrafted / learned (paper: 241.92 / 48.94 = {PAPER_RATIO:.1f}; target >= "
          f"{TARGET_RATIO:g}):")  # fmt: skip
    ratios = {}
    for key in ("eager", "onnxruntime"):
        ratios[key] = hand / statistics.mean(times[key])
        verdict = "met" if ratios[key] >= TARGET_RATIO else "NOT met"
        print(f"  {key:<12} {ratios[key]:5.2f}   target {verdict}")
    rate = 2 * MATMUL_N**3 / statistics.median(times["matmul"]) / 1e6  # GFLOP/s
    floor = info["gflop"] / rate * 1e3
    print(f"bound: fp32 matmul runs at {rate:.0f} GFLOP/s here (median, timed with every "
          f"sample); the network's {info['gflop']:.2f} GFLOP alone take >= {floor:.1f} ms at "
          f"that rate, so handcrafted / learned <= {hand / floor:.1f} on this machine")  # fmt: skip
    return ratios


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=250, help="samples timed (default 250, the paper's)")
    p.add_argument("--clouds", type=int, default=6, help="simulated clouds cycled (default 6: "
                   "one per environment)")  # fmt: skip
    p.add_argument("--kitti", action="store_true", help="also cycle the two real KITTI scans")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--checkpoint", type=Path, help="time this checkpoint's network")
    group.add_argument("--model", default=default_choice("model"), help="model config "
                       "(name or YAML path) of the U-Net timed (default: make train's, "
                       f"{default_choice('model')})")  # fmt: skip
    p.add_argument("--threads", type=int, help="torch / onnxruntime threads (default: cores)")
    p.add_argument("--out", type=Path, default=Path("outputs/timing"),
                   help="where the docs' table goes (OUT/tables/timing.md)")  # fmt: skip
    args = p.parse_args(argv)
    if args.n < 2 or args.clouds < 0 or not (args.clouds or args.kitti):
        p.error("need --n >= 2 and --clouds >= 1 (or --clouds 0 --kitti: the KITTI scans only)")
    if args.threads:
        torch.set_num_threads(args.threads)
    info_malloc = "keeps freed memory" if keep_freed_memory() else "as it is (not glibc)"
    times, info = measure(args)
    info["malloc"] = info_malloc
    command = "python -m benchmarks.timing" + "".join(f" {a}" for a in (argv or sys.argv[1:]))
    printed_table(args.out / "tables" / "timing.md", command,
                  lambda: report(times, info, args.n))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
