"""Inference cost of PartialConv U-Net configurations side by side, every figure from one run.

For each configuration -- a conf/model name or YAML path, or a built-in sweep entry
(overrides of conf/model/pconv_unet.yaml) -- prints the parameters, the GFLOP of one
forward pass and the median batch-1 inference time at 400 x 400 in eager PyTorch and in
onnxruntime. Stages are timed in rounds (a few calls of each configuration per round, as
``bench_models.py`` does), so slow spells of a shared machine hit them alike. The handcrafted /
learned ratio needs the mapping pipeline's real inputs and runs in ``benchmarks/timing.py
--model <name>``.

    python -m benchmarks.unet_configs [pconv_unet pconv_unet_fast ...] [--sweep]
                                             [--repeats 30] [--threads 2] [--no-onnx]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from collections.abc import Callable
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from tabulate import tabulate

from benchmarks.common import model_config, time_round_robin
from benchmarks.models import forward_flops
from riskcvar.config import CONF_DIR, to_dataclass
from riskcvar.deploy.runtime import keep_freed_memory
from riskcvar.models import ModelConfig, build_model, n_parameters
from riskcvar.models.onnx import example_inputs, export_onnx, onnx_session, run_onnx

MODEL_CONF = CONF_DIR / "model"
SIZE = 400
#: Cheap configurations worth a look: overrides of conf/model/pconv_unet.yaml's section.
SWEEP: dict[str, str] = {
    "d4 w8-64 k5,3 f3": "depth=4 widths=[8,16,32,64] kernels=[5,3]",
    "d4 w8-64 k5,3 f1": "depth=4 widths=[8,16,32,64] kernels=[5,3] final_kernel=1",
    "d4 w8-64 k3 f1": "depth=4 widths=[8,16,32,64] kernels=[3] final_kernel=1",
    "d4 w8-32 k3 f1": "depth=4 widths=[8,16,16,32] kernels=[3] final_kernel=1",
    "d4 w8-32 k3 d1,3 f1": "depth=4 widths=[8,16,16,32] kernels=[3] final_kernel=1 "
    "decoder_kernels=[1,3]",
    "d4 w8-32 k3 d1 f1": "depth=4 widths=[8,16,16,32] kernels=[3] final_kernel=1 decoder_kernel=1",
    "d4 w16-64 k5,3 f1": "depth=4 widths=[16,32,64,64] kernels=[5,3] final_kernel=1",
    "d5 w8-32 k3 d1,3 f1": "depth=5 widths=[8,16,16,32] kernels=[3] final_kernel=1 "
    "decoder_kernels=[1,3]",
    "d3 w8-32 k3 f1": "depth=3 widths=[8,16,32] kernels=[3] final_kernel=1",
}
Stage = Callable[[], object]


def sweep_config(overrides: str) -> ModelConfig:
    """conf/model/pconv_unet.yaml with ``pconv_unet.<override>`` applied for each
    space-separated override."""
    with initialize_config_dir(config_dir=str(MODEL_CONF), version_base=None):
        node = compose("pconv_unet", overrides=[f"pconv_unet.{o}" for o in overrides.split()])
    return to_dataclass(ModelConfig, node)


def stages(configs: dict[str, ModelConfig], workdir: Path, onnx: bool):
    """Per configuration: its eager (and onnxruntime) callable, parameters and GFLOP."""
    timed: dict[str, Stage] = {}
    facts: dict[str, tuple[int, float]] = {}
    for name, cfg in configs.items():
        if cfg.backbone != "pconv_unet":
            raise ValueError(f"{name}: backbone {cfg.backbone!r}; this benchmark times U-Nets")
        torch.manual_seed(0)
        model = build_model(cfg).eval()
        inputs = example_inputs(model, (SIZE, SIZE))

        def eager(model=model, inputs=inputs):
            with torch.no_grad():
                return model.var_cvar(*inputs)

        facts[name] = (n_parameters(model), forward_flops(eager) / 1e9)
        timed[f"{name}|eager"] = eager
        if onnx:
            path = export_onnx(model, workdir / f"{len(timed)}.onnx", inputs)
            session = onnx_session(path, threads=torch.get_num_threads())
            timed[f"{name}|onnxruntime"] = lambda s=session, i=inputs: run_onnx(s, i)
    return timed, facts


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("configs", nargs="*", help="conf/model names or YAML paths")
    p.add_argument("--sweep", action="store_true", help="also the built-in SWEEP entries")
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--threads", type=int, help="torch / onnxruntime threads (default: cores)")
    p.add_argument("--no-onnx", action="store_true", help="skip onnxruntime")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    configs = {name: model_config(name) for name in args.configs}
    if args.sweep or not configs:
        configs.update({name: sweep_config(o) for name, o in SWEEP.items()})
    kept = keep_freed_memory()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, load average "
          f"{os.getloadavg()[0]:.1f}, malloc keeps freed memory: {kept}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        timed, facts = stages(configs, Path(tmp), not args.no_onnx)
        times = time_round_robin(timed, args.repeats, block=3)
    rows = []
    for name, cfg in configs.items():
        u = cfg.pconv_unet
        med = {r: statistics.median(times[f"{name}|{r}"]) for r in ("eager", "onnxruntime")
               if f"{name}|{r}" in times}  # fmt: skip
        onnx = f"{med['onnxruntime']:.1f}" if "onnxruntime" in med else ""
        params, gflop = facts[name]
        decoder = u.decoder_level_kernels()[u.output_stride - 1 :]  # the last layer's first
        rows.append([name, u.depth, u.widths, u.kernels, decoder, u.output_stride,
                     f"{params:,}", f"{gflop:.2f}", f"{med['eager']:.1f}", onnx])  # fmt: skip
    print(f"\nbatch 1 at {SIZE} x {SIZE}, median of {args.repeats} calls each (ms)")
    heads = ["config", "depth", "widths", "kernels", "decoder kernels (last layer first)",
             "output stride", "params", "GFLOP", "eager ms", "onnxruntime ms"]  # fmt: skip
    print(tabulate(rows, headers=heads, tablefmt="github"))


if __name__ == "__main__":
    main()
