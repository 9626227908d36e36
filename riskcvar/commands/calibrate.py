"""``riskcvar-calibrate MODEL DATASET -o calibration.json``: recalibrate a model's alpha for a
place from labelled samples of it.

The samples are a dataset of the place (``riskcvar-import-bag`` with ``--label-draws``, or a
simulated one), taken in time order (world, then time); ``--first N`` uses the first N (what a
robot has labelled of a new place), ``--environment`` one environment's. The isotonic map
alpha -> alpha' (``riskcvar.calibrate``) makes the model's randomized implied alpha on those
samples the asked alpha; ``riskcvar-costmap --calibration FILE``, ``riskcvar-stream`` and
``riskcvar-export --calibration`` apply it. The model must be a checkpoint: the fit runs its
network at 99 alphas per sample.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from riskcvar.cli import check_output, configure_logging, run_command
from riskcvar.data.datamodule import SampleSet
from riskcvar.data.store import Dataset
from riskcvar.deploy.predictor import load_checkpoint
from riskcvar.models.metadata import ModelFileError
from riskcvar.training.val_calibration import validation_calibration

log = logging.getLogger("riskcvar.deploy")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="riskcvar-calibrate", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("model", type=Path, help="a .ckpt of riskcvar-train")
    p.add_argument("dataset", type=Path, help="a dataset directory of labelled samples")
    p.add_argument("-o", "--out", type=Path, required=True, help="the calibration .json")
    p.add_argument("--first", type=int, help="the first N samples in time order (default all)")
    p.add_argument("--environment", help="only this environment's samples")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def calibrate(args: argparse.Namespace) -> Path:
    out = check_output(args.out, ".json", [args.model, args.dataset])
    if args.model.suffix.lower() != ".ckpt":
        raise ModelFileError(f"{args.model}: calibrating needs the checkpoint (.ckpt), "
                             "whose network runs at every alpha")  # fmt: skip
    if args.first is not None and args.first < 1:
        raise ValueError(f"--first {args.first}: give at least one sample")
    net = load_checkpoint(args.model).net
    data = Dataset(args.dataset)
    man = data.manifest.reset_index(drop=True)
    if args.environment is not None:
        man = man[man["environment"] == args.environment]
        if man.empty:
            known = sorted(data.manifest["environment"].unique())
            raise ValueError(f"{args.dataset}: no samples of environment "
                             f"{args.environment!r} (it has {known})")  # fmt: skip
    rows = man.sort_values(["world", "time"]).index.to_numpy()[: args.first]
    source = f"{args.dataset} ({len(rows)} samples)"
    calibration = validation_calibration(net, SampleSet(data, rows), source=source)
    calibration.save(out)
    bar = ", ".join(f"{a:g} -> {float(calibration(a)):.3f}" for a in (0.1, 0.5, 0.9))
    log.info("wrote %s: alpha recalibrated on %s: %s", out, source, bar)
    return out


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    configure_logging(args.quiet, p.prog)
    return run_command(p.prog, lambda: calibrate(args), [args.model, args.dataset])


if __name__ == "__main__":
    sys.exit(main())
