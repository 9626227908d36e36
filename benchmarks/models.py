"""Benchmark of the costmap networks on this machine, every figure from one run.

Prints, for the default PartialConv U-Net and LinkNet-VGG19 at the paper's 400 x 400 grid
(0.1 m; voxel grid 80 x 80), batch 1: the median inference time in eager PyTorch and in
onnxruntime, the FLOPs of one call (convolutions and matrix products, counted by
torch.utils.flop_counter) and the achieved GFLOP/s; the training step (forward + backward)
at 160 x 160, batch 4, without and with (+shift) the monotonicity term's second forward
pass; the machine's fp32 matmul GFLOP/s, timed in the same rounds; and the
paper's figure (48.94 ms).

Stages are timed in rounds (a few calls of each stage per round), so slow spells of this
shared machine hit them alike and their ratios are fair. To add a stage (e.g. the
handcrafted costmap), add a function returning a zero-argument callable to ``stages`` below;
it is timed with the others.

    python -m benchmarks.models [--repeats 30] [--size 400] [--no-onnx]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

import torch
from tabulate import tabulate
from torch.utils.flop_counter import FlopCounterMode

from benchmarks.common import Stage, model_config, printed_table, time_round_robin
from riskcvar.channels import VoxelSpec
from riskcvar.conf_schemas import default_choice
from riskcvar.deploy.runtime import keep_freed_memory
from riskcvar.grid import GridSpec
from riskcvar.losses import CVaRLoss
from riskcvar.mapping.features import voxel_shape as mapping_voxel_shape
from riskcvar.models import build_model, n_parameters
from riskcvar.models.onnx import example_inputs, export_onnx, onnx_session, run_onnx

PAPER_LEARNED_MS = 48.94  # the paper's Table computation_time, CVaR-learning costmap
TARGET_UNET_MS = 60.0
#: the U-Net config ``make train`` trains (conf/train.yaml), timed beside pconv_unet
DEFAULT_MODEL = default_choice("model")
MATMUL_N = 1024
MATMUL = f"matmul {MATMUL_N}^3 fp32"


def voxel_shape(grid: GridSpec) -> tuple[int, int]:
    """The default voxel grid's (n, n) over ``grid`` (the mapping's own rule)."""
    return mapping_voxel_shape(grid, VoxelSpec())[1:]


def matmul(n: int = MATMUL_N) -> Stage:
    """An n x n fp32 matrix product: the machine's reference rate, timed with the models."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    return lambda: a @ b


def forward_flops(fn: Stage) -> int:
    """FLOPs of one call of ``fn`` (2 per multiply-add; convolutions and matrix products)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


# --- stages: each returns a zero-argument callable that runs once ----------------------------


def eager_inference(model, inputs) -> Stage:
    model.eval()

    def run():
        with torch.no_grad():
            return model.var_cvar(*inputs)

    return run


def onnx_inference(model, inputs, workdir: Path, name: str) -> Stage:
    path = export_onnx(model, workdir / f"{name}.onnx", inputs)
    session = onnx_session(path, threads=torch.get_num_threads())
    return lambda: run_onnx(session, inputs)


def train_step(model, inputs, shifted: bool = False) -> Stage:
    """Forward + backward of the CVaR loss on a batch; with ``shifted``, also the
    monotonicity term's second forward pass at alpha + delta (what training really runs)."""
    model.train()
    loss = CVaRLoss() if shifted else CVaRLoss(lambda_m=0.0)
    features, mask, alpha, *rest = inputs
    voxels = rest[0] if rest else None
    r = torch.rand_like(alpha)

    def run():
        out = model(features, mask, alpha, voxels)
        terms = loss(
            out,
            r,
            alpha,
            mask,
            shifted=lambda d: model(features, mask, (alpha + d).clamp(max=1.0), voxels),
        )
        terms["loss"].backward()
        model.zero_grad(set_to_none=True)

    return run


def stages(args, workdir: Path) -> tuple[dict[str, Stage], dict[str, int], dict[str, int]]:
    """The timed stages, the FLOPs of one call of each, and each model's parameter count."""
    grid = GridSpec(size=args.size, resolution=40.0 / args.size)  # 40 m square, as the paper
    train_grid = GridSpec(size=160, resolution=0.25)
    timed: dict[str, Stage] = {MATMUL: matmul()}
    flops: dict[str, int] = {MATMUL: 2 * MATMUL_N**3}
    params: dict[str, int] = {}
    for backbone in dict.fromkeys((DEFAULT_MODEL, "pconv_unet", "linknet_voxel")):
        torch.manual_seed(0)
        model = build_model(model_config(backbone))
        params[backbone] = n_parameters(model)
        inputs = example_inputs(model, grid.shape, voxel_shape(grid))
        name = f"{backbone} eager"
        timed[name] = eager_inference(model, inputs)
        flops[name] = forward_flops(timed[name])
        if not args.no_onnx:
            timed[f"{backbone} onnxruntime"] = onnx_inference(model, inputs, workdir, backbone)
            flops[f"{backbone} onnxruntime"] = flops[name]
        train_inputs = example_inputs(model, train_grid.shape, voxel_shape(train_grid), batch=4)
        trained = build_model(model_config(backbone))
        for shifted in (False, True):
            name = f"{backbone} train step 160x160 b4" + (" +shift" if shifted else "")
            timed[name] = train_step(trained, train_inputs, shifted)
            flops[name] = forward_flops(timed[name])
    return timed, flops, params


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--size", type=int, default=400, help="costmap cells per side (40 m)")
    p.add_argument("--no-onnx", action="store_true", help="skip onnxruntime")
    p.add_argument("--out", type=Path, default=Path("outputs/bench-models"),
                   help="where the docs' table goes (OUT/tables/bench-models.md)")  # fmt: skip
    args = p.parse_args(argv)
    command = "python -m benchmarks.models" + "".join(f" {a}" for a in (argv or sys.argv[1:]))
    printed_table(args.out / "tables" / "bench-models.md", command, lambda: measure(args))


def measure(args: argparse.Namespace) -> None:
    """Time the networks and print the table."""

    kept = keep_freed_memory()  # as the deployment's repeated inference runs (see its docs)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, malloc keeps freed "
          f"memory: {kept}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        timed, flops, params = stages(args, Path(tmp))
        times = time_round_robin(timed, args.repeats)

    rows = []
    for name, ts in times.items():
        med = statistics.median(ts)
        rows.append(
            [
                name,
                f"{med:.1f}",
                f"{statistics.mean(ts):.1f} +- {statistics.stdev(ts):.1f}",
                f"{flops[name] / 1e9:.2f}",
                f"{flops[name] / med / 1e6:.1f}",
            ]
        )
    vox = voxel_shape(GridSpec(args.size, 40.0 / args.size))
    print(
        f"\ninference: batch 1 at {args.size} x {args.size} (voxels {vox}); "
        f"{args.repeats} calls of each stage"
    )
    heads = ["stage", "median ms", "mean +- std ms", "GFLOP / call", "GFLOP/s"]
    print(tabulate(rows, headers=heads, tablefmt="github"))
    for backbone, n in params.items():
        print(f"{backbone}: {n:,} parameters")
    mm = flops[MATMUL] / statistics.median(times[MATMUL]) / 1e6
    print(f"machine: fp32 matmul {mm:.1f} GFLOP/s (median, timed in the same rounds)")
    unet = statistics.median(times[f"{DEFAULT_MODEL} eager"])
    verdict = "met" if unet <= TARGET_UNET_MS else "NOT met"
    print(
        f"default U-Net ({DEFAULT_MODEL}) eager {unet:.1f} ms: target <= {TARGET_UNET_MS:.0f} ms "
        f"{verdict} "
        f"(paper's learned costmap: {PAPER_LEARNED_MS} ms)"
    )


if __name__ == "__main__":
    main()
