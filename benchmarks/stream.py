"""The stream a user runs: ``riskcvar-stream`` on KITTI clouds at the paper's 400 x 400 grid of
0.1 m, with its default outputs, beside the handcrafted-only pipeline, in one run.

    python -m benchmarks.stream [--model last.ckpt] [--n 24] [--grid-size 400]
                                [--resolution 0.1] [--ros-out] [--out outputs/bench-stream]

Inputs: ``--n`` KITTI scans written as ``.bin`` files -- the repository's two real scans
(tests/fixtures/kitti, HDL-64E 1.73 m above the road), each turned about the sensor's z axis in
steps of 360 / n degrees, so every file is a different cloud of a real sensor's geometry. The
model is ``--model`` (a checkpoint) or the shipped default (make train-full's model; make
train's is the same network, and the timing does not depend on the weights; in a tree with no
shipped model, that network freshly initialised with a stand-in training feature density, so
each cloud pays the unfamiliar-terrain score as every trained model does); it is exported to
ONNX for the grid, as ``riskcvar-export --grid-size 400 --resolution 0.1`` does, and the
stream runs ``riskcvar.commands.stream.main`` itself on the directory:

* ``riskcvar-stream`` as a user runs it: its default outputs (an uncompressed npz per cloud,
  the handcrafted costmap the model reads), two clouds mapped at once on two cores
  (``--workers``), and with ``--ros-out`` the output bag too;
* the same with one worker (``--workers 1``), and with one worker and the npz deflated
  (``--compress``), the stream before this change: its handcrafted stage was up to twice
  ``make timing``'s because the stage times are wall times, and the deflating write-behind
  thread ran on the same two cores beside it;
* the handcrafted-only pipeline in the same process: reading, segmentation, elevation and
  the handcrafted costmap of each file, one after the other, no network, nothing written.

With ``--grids 160:0.25 400:0.1`` (and ``--models``: checkpoints, ``shipped`` for the default)
it times instead only ``riskcvar-stream`` as a user runs it, for every model on every grid,
and writes ``OUT/tables/stream-grids-LABEL.md`` (``--label``, e.g. quiet or loaded: the docs
hold one table of each).

Prints per configuration the steady-state rate (after ``WARMUP`` clouds, wall clock, reading
and writing included), the CPU time per cloud (all threads) and the mean time of every stage,
the machine's load, and writes that table for the docs (``OUT/tables/stream-rates.md``).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from time import perf_counter

import numpy as np
import torch
from tabulate import tabulate

from benchmarks.common import machine_line
from riskcvar import shipped
from riskcvar.channels import VoxelSpec
from riskcvar.commands import stream as stream_command
from riskcvar.conf_schemas import compose_yaml, default_choice
from riskcvar.config import CONF_DIR, to_dataclass
from riskcvar.cost import CostConfig, costmap, with_kitti_sensor
from riskcvar.deploy.onnx_file import write_metadata
from riskcvar.deploy.predictor import (
    Checkpoint,
    Predictor,
    TorchPredictor,
    load_checkpoint,
    load_predictor,
    onnx_metadata,
)
from riskcvar.deploy.sources import SensorPose, cloud_from_file
from riskcvar.deploy.stream import STAGES, WARMUP, StageTimer
from riskcvar.grid import GridSpec
from riskcvar.io.files import atomic_write_text
from riskcvar.io.readers import read_points
from riskcvar.mapping import MappingConfig, build_map
from riskcvar.models import ModelConfig, build_model
from riskcvar.models.metadata import ONNX_DENSITY
from riskcvar.models.onnx import example_inputs, export_onnx
from riskcvar.unfamiliar import INPUT_CHANNELS, FeatureDensity

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT / "tests" / "fixtures" / "kitti"
#: A VLP-16 turns at 10 Hz; the target is twice that, reading and writing included.
TARGET_HZ = 20.0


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


def shipped_model() -> Path | None:
    """The shipped default model's checkpoint (``riskcvar.shipped``), if this tree has one."""
    try:
        return shipped.SHIPPED / shipped.card()["checkpoint"]
    except shipped.NoShippedModel:
        return None


def checkpoint_of(model: Path | None, grid: GridSpec) -> tuple[Checkpoint, str]:
    """The timed network as a ``Checkpoint`` on ``grid``: a training checkpoint's (default
    the shipped model's), or, with none shipped, the default model config's freshly
    initialised."""
    if model is None and shipped_model() is not None:
        model = shipped_model()
    if model is not None:
        ckpt = load_checkpoint(model)
        mapping = replace(ckpt.mapping_for(None), grid=grid)
        return replace(ckpt, mapping=mapping), f"{_shown(model)} ({ckpt.model.backbone})"
    name = default_choice("model")
    cfg = to_dataclass(ModelConfig, compose_yaml(CONF_DIR / "model" / f"{name}.yaml"))
    torch.manual_seed(0)
    net = build_model(cfg).eval()
    ckpt = Checkpoint(net, cfg, VoxelSpec(), MappingConfig(grid=grid), Path(f"{name}.ckpt"))
    return ckpt, f"{name} (the default model, fresh weights)"


def _shown(path: Path) -> Path:
    """``path`` relative to the working directory where it lies below it (the docs' tables
    name the repository's files, not this machine's folders)."""
    try:
        return Path(path).resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        return Path(path)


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


def handcrafted_only(files: list[Path], grid: GridSpec) -> StageTimer:
    """Reading, segmentation, elevation and the handcrafted costmap of each file, in turn."""
    mapping, cost = MappingConfig(grid=grid), CostConfig(robot=with_kitti_sensor())
    timer = StageTimer()
    for path in files:
        t0 = perf_counter()
        cloud = cloud_from_file(path, SensorPose.kitti()).cloud
        stages = {"read": perf_counter() - t0}
        maps = build_map(cloud, mapping, voxels=False, features=False, timings=stages)
        t1 = perf_counter()
        costmap(maps.elevation, maps.obstacles, cost)
        stages["handcrafted"] = perf_counter() - t1
        timer.add(stages)
    return timer


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, help="a training checkpoint (default: the shipped one)")
    p.add_argument("--n", type=int, default=24, help="clouds (default 24)")
    p.add_argument("--grid-size", type=int, default=400)
    p.add_argument("--resolution", type=float, default=0.1)
    p.add_argument("--ros-out", action="store_true", help="also write the output bag")
    p.add_argument("--out", type=Path, default=Path("outputs/bench-stream"))
    p.add_argument(
        "--grids",
        nargs="+",
        type=grid_arg,
        metavar="SIZE:RES",
        help="time only the default stream, for every --models on each grid",
    )
    p.add_argument(
        "--models",
        nargs="+",
        default=["shipped"],
        help="with --grids: checkpoints, or 'shipped' (default)",
    )
    p.add_argument("--label", default="run", help="with --grids: the table's name suffix")
    args = p.parse_args(argv)
    if args.n <= WARMUP:
        p.error(f"--n must exceed the {WARMUP} warm-up clouds")
    if args.grids:
        return grid_rates(args)
    grid = GridSpec(args.grid_size, args.resolution)
    ckpt, name = checkpoint_of(args.model, grid)
    if ckpt.density is None:
        ckpt, name = with_stand_in_density(ckpt), f"{name}, a stand-in feature density"
    configs = {
        "riskcvar-stream (default)": [],
        "--workers 1": ["--workers", "1"],
        "--workers 1 --compress": ["--workers", "1", "--compress"],
    }
    loads, timers = [os.getloadavg()[0]], {}
    with tempfile.TemporaryDirectory(prefix="bench_stream_") as tmp:
        work = Path(tmp)
        (work / "clouds").mkdir()
        files = write_clouds(work / "clouds", args.n)
        model = export(ckpt, work)
        for label, extra in configs.items():
            out = work / f"out{len(timers)}"
            argv = [str(work / "clouds"), "--model", str(model), "--kitti", "-o", str(out),
                    "--warmup", str(WARMUP), "-q", *extra]  # fmt: skip
            if args.ros_out:
                argv += ["--ros-out", str(work / f"bag{len(timers)}")]
            timers[label] = run_command(argv)
            loads.append(os.getloadavg()[0])
        timers["handcrafted only, in turn"] = handcrafted_only(files, grid)
    loads.append(os.getloadavg()[0])
    text = table(timers, grid, name, args, max(loads))
    atomic_write_text(args.out / "tables" / "stream-rates.md", text + "\n")
    print(text)
    met = timers["riskcvar-stream (default)"].rate >= TARGET_HZ
    print(f"\ntarget >= {TARGET_HZ:g} Hz at {grid.size} x {grid.size}: "
          f"{'met' if met else 'not met'}")  # fmt: skip
    return 0


def grid_arg(text: str) -> GridSpec:
    """``SIZE:RES`` (cells, m) as a grid."""
    try:
        size, res = text.split(":")
        return GridSpec(int(size), float(res))
    except ValueError as err:
        msg = f"a grid is SIZE:RESOLUTION, e.g. 400:0.1 ({err})"
        raise argparse.ArgumentTypeError(msg) from None


def model_name(model: str) -> str:
    """A --models entry as the table names it: a checkpoint by its run's directory."""
    path = Path(model)
    return path.parent.parent.name if path.parent.name == "checkpoints" else model


def grid_rates(args: argparse.Namespace) -> int:
    """``riskcvar-stream`` with its defaults for every model of ``args.models`` on every grid
    of ``args.grids``: rate, CPU time per cloud, and the handcrafted and network stages, one
    row each."""
    rows, loads = [], [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory(prefix="bench_stream_") as tmp:
        work = Path(tmp)
        (work / "clouds").mkdir()
        write_clouds(work / "clouds", args.n)
        for model in args.models:
            for grid in args.grids:
                ckpt, _ = checkpoint_of(None if model == "shipped" else Path(model), grid)
                if ckpt.density is None:
                    ckpt = with_stand_in_density(ckpt)
                run = work / f"run{len(rows)}"
                run.mkdir()
                path = export(ckpt, run)
                argv = [str(work / "clouds"), "--model", str(path), "--kitti", "-o",
                        str(run / "out"), "--warmup", str(WARMUP), "-q"]  # fmt: skip
                timer = run_command(argv)
                loads.append(os.getloadavg()[0])
                ms = timer.stage_ms()
                rows.append([model_name(model), f"{grid.size} x {grid.size} at {grid.resolution} m",
                             f"{timer.rate:.2f}", f"{timer.cpu_ms:.1f}",
                             f"{timer.cpu_bound_hz()[1]:.1f}", f"{ms['handcrafted'][0]:.1f}",
                             f"{ms['network'][0]:.1f}"])  # fmt: skip
    grids = " ".join(f"{g.size}:{g.resolution}" for g in args.grids)
    head = (
        f"`python -m benchmarks.stream --grids {grids}"
        f" --models {' '.join(args.models)} --label {args.label}`: `riskcvar-stream` with its "
        f"defaults (2 workers, npz written) on {args.n} KITTI clouds; {machine_line()}, load "
        f"average {min(loads):.1f}-{max(loads):.1f}. 'CPU bound' is the rate the CPU time per "
        "cloud allows on all cores of an idle machine; stage times are wall times (two clouds "
        "share the cores)."
    )
    headers = ["model", "grid", "rate (Hz)", "CPU per cloud (ms)", "CPU bound (Hz)",
               "handcrafted (ms)", "network (ms)"]  # fmt: skip
    text = head + "\n\n" + tabulate(rows, headers=headers, tablefmt="github")
    atomic_write_text(args.out / "tables" / f"stream-grids-{args.label}.md", text + "\n")
    print(text)
    return 0


def export(ckpt: Checkpoint, work: Path) -> Path:
    """The network as riskcvar-export writes it for the grid (its metadata, density too)."""
    return predictor(ckpt, "onnxruntime", work, None).path


def run_command(argv: list[str]) -> StageTimer:
    """``riskcvar-stream ARGV`` in this process (``riskcvar.commands.stream.run``, the command's
    own work: the same parser, inputs, outputs and pipeline), its printed table kept out of
    the way; returns its timer."""
    args = stream_command.parser().parse_args(argv)
    with contextlib.redirect_stdout(io.StringIO()):
        return stream_command.run(args)


def table(timers: dict[str, StageTimer], grid: GridSpec, name: str, args, load: float) -> str:
    """The rates, CPU times and stage means, one column per configuration."""
    keys = list(timers)
    ms = {k: t.stage_ms() for k, t in timers.items()}
    rows = [
        ["rate (Hz, steady state, wall)", *[f"{timers[k].rate:.2f}" for k in keys]],
        ["CPU time per cloud, all threads (ms)", *[f"{timers[k].cpu_ms:.1f}" for k in keys]],
    ]
    for stage in (*STAGES, "compute"):
        rows.append([f"{stage} (ms)", *[f"{ms[k][stage][0]:.1f}" for k in keys]])
    head = (
        f"`python -m benchmarks.stream` (`make bench-stream`): {args.n} KITTI clouds (two real "
        f"scans, turned), {grid.size} x {grid.size} cells of {grid.resolution} m, network "
        f"{name} in onnxruntime; {machine_line()}, load average up to {load:.1f}. Stage "
        "times are wall times of each cloud; with two workers two clouds share the cores, "
        "so a stage's time is up to twice its time alone while the rate rises."
    )
    return head + "\n\n" + tabulate(rows, headers=["", *keys], tablefmt="github")


if __name__ == "__main__":
    sys.exit(main())
