"""``riskcvar-export CHECKPOINT -o model.onnx``: a training checkpoint -> an ONNX file that
onnxruntime runs, with its configs, calibration and density in the metadata and a parity check
against eager PyTorch (``riskcvar.deploy.onnx_file``).

    riskcvar-export logs/train/runs/<run>/checkpoints/last.ckpt -o model.onnx
    riskcvar-export model.ckpt -o model_400.onnx --grid-size 400 --resolution 0.1
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from pathlib import Path

from riskcvar.calibrate import load_calibration
from riskcvar.cli import check_output, configure_logging, run_command
from riskcvar.deploy.onnx_file import export_checkpoint
from riskcvar.mapping import MappingConfig
from riskcvar.models.metadata import load_section

#: The lowest ONNX opset the networks export to (their pads and strided slices need 13).
MIN_OPSET = 13


def _positive(kind: type) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
        return value

    return parse


def _opset(text: str) -> int:
    from torch.onnx._constants import ONNX_TORCHSCRIPT_EXPORTER_MAX_OPSET as most

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if not MIN_OPSET <= value <= most:
        raise argparse.ArgumentTypeError(f"the networks export to opsets {MIN_OPSET}..{most}, "
                                         f"got {value}")  # fmt: skip
    return value


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="riskcvar-export", description="Export a riskcvar checkpoint to ONNX."
    )
    p.add_argument("checkpoint", type=Path, help="a .ckpt of riskcvar-train")
    p.add_argument(
        "-o", "--out", type=Path, help="the .onnx file (default: next to the checkpoint, same name)"
    )
    p.add_argument("--grid-size", type=_positive(int),
                   help="cells per side (default: the checkpoint's)")  # fmt: skip
    p.add_argument("--resolution", type=_positive(float),
                   help="m per cell (default: the checkpoint's)")  # fmt: skip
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
    p.add_argument("--opset", type=_opset, default=17,
                   help=f"ONNX opset, {MIN_OPSET} or above (default 17)")  # fmt: skip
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
