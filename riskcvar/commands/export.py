"""``riskcvar-export CHECKPOINT -o model.onnx``: a training checkpoint -> an ONNX file that
onnxruntime runs, with its configs, calibration and density in the metadata and a parity check
against eager PyTorch (``riskcvar.deploy.onnx_file``).

    riskcvar-export logs/train/runs/<run>/checkpoints/last.ckpt -o model.onnx
    riskcvar-export model.ckpt -o model_400.onnx --grid-size 400 --resolution 0.1
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from riskcvar.calibrate import load_calibration
from riskcvar.cli import check_output, configure_logging, run_command
from riskcvar.deploy.onnx_file import export_checkpoint
from riskcvar.mapping import MappingConfig
from riskcvar.models.metadata import load_section


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="riskcvar-export", description="Export a riskcvar checkpoint to ONNX."
    )
    p.add_argument("checkpoint", type=Path, help="a .ckpt of riskcvar-train")
    p.add_argument(
        "-o", "--out", type=Path, help="the .onnx file (default: next to the checkpoint, same name)"
    )
    p.add_argument("--grid-size", type=int, help="cells per side (default: the checkpoint's)")
    p.add_argument("--resolution", type=float, help="m per cell (default: the checkpoint's)")
    p.add_argument(
        "--mapping",
        type=Path,
        help="mapping config for a checkpoint that records "
        "none: conf/mapping/*.yaml or a dataset.yaml",
    )
    p.add_argument(
        "--calibration",
        type=Path,
        help="an alpha recalibration (riskcvar.calibrate JSON) to record in the metadata",
    )
    p.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")
    p.add_argument("--no-check", action="store_true", help="skip the onnxruntime parity check")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    configure_logging(args.quiet, p.prog)

    def work() -> None:
        out = check_output(args.out or args.checkpoint.with_suffix(".onnx"), ".onnx",
                           [args.checkpoint])  # fmt: skip
        mapping = load_section(MappingConfig, args.mapping, "mapping") if args.mapping else None
        export_checkpoint(
            args.checkpoint,
            out,
            grid_size=args.grid_size,
            resolution=args.resolution,
            mapping=mapping,
            opset=args.opset,
            check=not args.no_check,
            calibration=load_calibration(args.calibration) if args.calibration else None,
        )

    return run_command(p.prog, work, [args.checkpoint, args.mapping])


if __name__ == "__main__":
    sys.exit(main())
