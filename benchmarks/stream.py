"""The streaming rate: ``riskcvar-stream`` over a directory of clouds at the paper's 400 x 400
grid of 0.1 m, onnxruntime and eager PyTorch side by side, with the per-stage times.

    python -m benchmarks.stream [--model last.ckpt] [--n 24] [--grid-size 400]
                                       [--resolution 0.1] [--threads 2] [--npz] [--baseline]
                                       [--density] [--alphas 0.1 0.5 0.9]

Inputs: ``--n`` KITTI scans written as ``.bin`` files -- the repository's two real scans
(tests/fixtures/kitti, HDL-64 1.73 m above the road), each turned about the sensor's z axis in
steps of 360 / n degrees, so every file is a different cloud of a real sensor's geometry. The
stream reads them in name order (the reading thread overlapping the work), maps each with the
model's mapping at the chosen grid, and runs the network: the checkpoint's (``--model``; the
network is fully convolutional, so a model trained on 160 cells of 0.25 m runs at 400 cells of
0.1 m -- its accuracy there is another question) or, by default, conf/train.yaml's
model freshly initialised (the rate does not depend on the weights). Outputs: an output bag of
OccupancyGrid + GridMap messages (``--ros-out``) for every cloud; ``--npz`` adds the npz files,
``--baseline`` the handcrafted costmap (the learned costmap alone is the default: that is what
the rate target is about).

It runs the stream as ``riskcvar-stream`` does (``riskcvar.deploy.stream.stream_samples``,
the same loop), on a network built here so that a fresh one needs no checkpoint file.

Prints the steady-state rate (after ``WARMUP`` clouds, wall clock, reading and writing
included) and the mean time of every stage for each runtime, and the machine's load.

``--alphas A B ...`` times several alphas per cloud three ways, for each runtime: the first
alpha alone, every alpha a full pass (the stream before ``risk_maps.risk_costmaps``: mapping,
handcrafted costmap and unfamiliar score redone per alpha) and the cloud mapped once, and
prints the ratios. ``--density`` gives the fresh network a stand-in training feature density,
so each cloud pays the unfamiliar-terrain score (of its input features) as every model trained
now does.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tabulate import tabulate

from riskcvar.channels import VoxelSpec
from riskcvar.conf_schemas import compose_yaml, default_choice
from riskcvar.config import CONF_DIR, to_dataclass
from riskcvar.cost import CostConfig, with_kitti_sensor
from riskcvar.deploy.onnx_file import write_metadata
from riskcvar.deploy.predictor import (
    Checkpoint,
    Predictor,
    TorchPredictor,
    load_checkpoint,
    load_predictor,
    onnx_metadata,
)
from riskcvar.deploy.ros_out import CostmapBagWriter
from riskcvar.deploy.sources import SensorPose
from riskcvar.deploy.stream import STAGES, WARMUP, CostmapStream, stream_samples
from riskcvar.deploy.stream_inputs import file_samples
from riskcvar.grid import GridSpec
from riskcvar.io.readers import read_points
from riskcvar.mapping import MappingConfig
from riskcvar.models import ModelConfig, build_model
from riskcvar.models.metadata import ONNX_DENSITY
from riskcvar.models.onnx import example_inputs, export_onnx
from riskcvar.unfamiliar import INPUT_CHANNELS, FeatureDensity

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT / "tests" / "fixtures" / "kitti"
#: The issue's target for mapping + learned costmap at 400 x 400 (the paper's pipeline: ~5 Hz).
TARGET_HZ = 10.0


def write_clouds(directory: Path, n: int) -> list[Path]:
    """``n`` KITTI .bin files: the real scans in turn, each turned by i * 360 / n degrees."""
    scans = [read_points(p) for p in sorted(KITTI.glob("*.bin"))]
    paths = []
    for i in range(n):
        cloud = scans[i % len(scans)]
        a = 2 * math.pi * i / n
        c, s = math.cos(a), math.sin(a)
        xyz = cloud.xyz @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]], np.float32)
        rows = np.column_stack([xyz, cloud.intensity]).astype("<f4")
        paths.append(directory / f"{i:03d}.bin")
        rows.tofile(paths[-1])
    return paths


def checkpoint_of(model: Path | None, grid: GridSpec) -> tuple[Checkpoint, str]:
    """The timed network as a ``Checkpoint`` on ``grid``: a training checkpoint's, or the
    default model config's, freshly initialised."""
    if model is not None:
        ckpt = load_checkpoint(model)
        mapping = replace(ckpt.mapping_for(None), grid=grid)
        return replace(ckpt, mapping=mapping), f"{model} ({ckpt.model.backbone})"
    name = default_choice("model")
    cfg = to_dataclass(ModelConfig, compose_yaml(CONF_DIR / "model" / f"{name}.yaml"))
    torch.manual_seed(0)
    net = build_model(cfg).eval()
    ckpt = Checkpoint(net, cfg, VoxelSpec(), MappingConfig(grid=grid), Path(f"{name}.ckpt"))
    return ckpt, f"{name} (the default model, fresh weights)"


def with_stand_in_density(ckpt: Checkpoint) -> Checkpoint:
    """``ckpt`` with an identity Gaussian of the input features as the training feature
    density, as ``riskcvar.job`` stores one (its score's value does not matter to the rate;
    a threshold no scan reaches keeps the warnings out)."""
    d = 2 * len(INPUT_CHANNELS)
    return replace(ckpt, density=FeatureDensity(np.zeros(d), np.eye(d), threshold=1e12))


def predictor(ckpt: Checkpoint, runtime: str, work: Path, threads: int | None) -> Predictor:
    """The network in ``runtime``: eager PyTorch, or onnxruntime on its export for the grid
    (with riskcvar-export's metadata, its density's too, loaded as ``riskcvar-stream`` loads a
    file)."""
    if runtime == "eager":
        return TorchPredictor(ckpt, ckpt.mapping)
    g = ckpt.mapping.grid
    path = work / "model.onnx"
    export_onnx(ckpt.net, path, example_inputs(ckpt.net, g.shape, None, voxels=ckpt.voxels))
    meta = onnx_metadata(ckpt, ckpt.mapping, "var_cvar")
    if ckpt.density is not None:
        meta[ONNX_DENSITY] = ckpt.density.to_json()
    write_metadata(path, meta)
    return load_predictor(path, threads=threads)


class PerAlphaStream(CostmapStream):
    """The stream as it ran several alphas before ``risk_maps.risk_costmaps``: each alpha of a
    cloud a full pass (reading checks, mapping, handcrafted costmap, unfamiliar score)."""

    def costmaps(self, cloud, sensor_pose=None, *, alphas=None, timings=None, **options):
        stages: dict[str, float] = {} if timings is None else timings
        results = []
        for alpha in alphas or [self.alpha]:
            results += super().costmaps(cloud, sensor_pose, alphas=[alpha], timings=stages,
                                        **options)  # fmt: skip
        if timings is None:
            self.timer.add(stages)
        return results


def run_stream(
    pred: Predictor,
    files: list[Path],
    args: argparse.Namespace,
    work: Path,
    tag: str,
    alphas: Sequence[float] = (0.9,),
    per_alpha: bool = False,
):
    """The stream over the files as ``riskcvar-stream DIR --kitti --alpha 0.9 --ros-out BAG``
    runs it (``--npz``: ``-o``; no ``--baseline``: ``--no-baseline``; ``alphas``: ``--alpha
    ...``, ``per_alpha`` the old way, a full pass each); returns its timer."""
    baseline = args.baseline or pred.handcrafted_inputs  # a model that reads it needs it
    cost = CostConfig(robot=with_kitti_sensor()) if baseline else None
    kind = PerAlphaStream if per_alpha else CostmapStream
    stream = kind(pred, alphas[0], cost=cost, baseline=baseline)
    samples = file_samples(files, SensorPose.kitti())
    with CostmapBagWriter(work / f"bag_{tag}") as writer:
        out = work / f"npz_{tag}" if args.npz else None
        stream_samples(stream, samples, alphas=alphas, out=out, writer=writer,
                       desc=f"{tag} stream")  # fmt: skip
    return stream.timer


def alpha_runs(pred: Predictor, files, args, work: Path, runtime: str) -> dict[str, object]:
    """The ``--alphas`` comparison's three streams of one runtime, by column name."""
    n = len(args.alphas)
    runs = {f"{runtime}: alpha {args.alphas[0]}": ((args.alphas[0],), False),
            f"{runtime}: {n} alphas, a pass each": (args.alphas, True),
            f"{runtime}: {n} alphas, mapped once": (args.alphas, False)}  # fmt: skip
    return {name: run_stream(pred, files, args, work, f"{runtime}{i}", alphas, per_alpha)
            for i, (name, (alphas, per_alpha)) in enumerate(runs.items())}  # fmt: skip


def alpha_ratios(timers: dict[str, object], n: int) -> list[str]:
    """Per runtime (columns in threes: one alpha, a pass each, mapped once): what mapping once
    saves, and what one more alpha costs either way."""
    lines, names = [], list(timers)
    for one, old, new in zip(names[::3], names[1::3], names[2::3], strict=True):
        runtime = one.split(":")[0]
        ms = {k: timers[k].stage_ms()["compute"][0] for k in (one, old, new)}
        net = {k: timers[k].stage_ms()["network"][0] for k in (one, old, new)}
        cpu = {k: timers[k].cpu_ms for k in (one, old, new)}
        lines.append(
            f"{runtime}, {n} alphas: mapped once / a pass each: mapping + costmaps "
            f"{ms[new]:.0f} / {ms[old]:.0f} ms = {ms[new] / ms[old]:.2f}, CPU "
            f"{cpu[new]:.0f} / {cpu[old]:.0f} ms = {cpu[new] / cpu[old]:.2f}, rate "
            f"x{timers[new].rate / timers[old].rate:.2f}; each alpha beyond the first: "
            f"{(ms[new] - ms[one]) / (n - 1):.0f} ms (the network "
            f"{(net[new] - net[one]) / (n - 1):.0f}) mapped once vs "
            f"{(ms[old] - ms[one]) / (n - 1):.0f} ms a pass each"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, help="a training checkpoint (default: fresh weights)")
    p.add_argument("--n", type=int, default=24, help="clouds (default 24)")
    p.add_argument("--grid-size", type=int, default=400)
    p.add_argument("--resolution", type=float, default=0.1)
    p.add_argument("--threads", type=int, help="onnxruntime / torch threads (default: all)")
    p.add_argument("--npz", action="store_true", help="write the npz files too")
    p.add_argument("--baseline", action="store_true", help="with the handcrafted costmap")
    p.add_argument(
        "--density",
        action="store_true",
        help="fresh weights: a stand-in feature density (the unfamiliar-score pass)",
    )
    p.add_argument(
        "--alphas",
        type=float,
        nargs="+",
        help="several alphas per cloud: one alpha vs a pass each vs mapped once",
    )
    p.add_argument("--runtimes", nargs="+", default=["onnxruntime", "eager"],
                   choices=["onnxruntime", "eager"])  # fmt: skip
    args = p.parse_args(argv)
    if args.n <= WARMUP:
        p.error(f"--n must exceed the {WARMUP} warm-up clouds")
    if args.alphas is not None and len(args.alphas) < 2:
        p.error("--alphas compares several alphas: give at least two")
    if args.threads:
        torch.set_num_threads(args.threads)
    grid = GridSpec(args.grid_size, args.resolution)
    ckpt, name = checkpoint_of(args.model, grid)
    if args.density and args.model is None:
        ckpt, name = with_stand_in_density(ckpt), f"{name}, a stand-in feature density"
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_stream_") as tmp:
        work = Path(tmp)
        (work / "clouds").mkdir()
        files = write_clouds(work / "clouds", args.n)
        timers = {}
        for runtime in args.runtimes:
            pred = predictor(ckpt, runtime, work, args.threads)
            if args.alphas:
                timers.update(alpha_runs(pred, files, args, work, runtime))
            else:
                timers[runtime] = run_stream(pred, files, args, work, runtime)
    load = max(load, os.getloadavg()[0])
    print(f"\n{args.n} KITTI clouds (two real scans, turned), {grid.size} x {grid.size} cells of "
          f"{grid.resolution} m; network {name}; handcrafted costmap "
          f"{'on' if args.baseline else 'off'}, npz {'on' if args.npz else 'off'}, output bag on; "
          f"{len(os.sched_getaffinity(0))} cores, load average up to {load:.1f}; unfamiliar "
          f"score {'on' if ckpt.density is not None else 'off'}")  # fmt: skip
    keys = list(timers)
    rows = [["rate (Hz, steady state, wall)", *[f"{timers[k].rate:.2f}" for k in keys]]]
    ms = {k: t.stage_ms() for k, t in timers.items()}
    for stage in (*STAGES, "compute", "total"):
        rows.append([f"{stage} (ms)", *[f"{ms[k][stage][0]:.2f} +- {ms[k][stage][1]:.2f}"
                                         for k in keys]])  # fmt: skip
    rows.append(["mapping + costmap rate (Hz)", *[f"{1e3 / ms[k]['compute'][0]:.1f}"
                                                   for k in keys]])  # fmt: skip
    rows.append(["CPU time per cloud, all threads (ms)", *[f"{timers[k].cpu_ms:.1f}"
                                                          for k in keys]])  # fmt: skip
    rows.append(["idle-machine rate at that CPU time: 1 core / all (Hz)",
                 *["{:.1f} / {:.1f}".format(*timers[k].cpu_bound_hz()) for k in keys]])  # fmt: skip
    print(tabulate(rows, headers=["", *keys], tablefmt="github"))
    if args.alphas:
        print("\n".join(alpha_ratios(timers, len(args.alphas))))
    met = [k for k in keys if timers[k].rate >= TARGET_HZ]
    print(f"target >= {TARGET_HZ:g} Hz (the stream's wall-clock rate): "
          f"{'met by ' + ', '.join(met) if met else 'not met'}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
