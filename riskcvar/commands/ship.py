"""``python -m riskcvar.commands.ship RUN [--out riskcvar/shipped]`` (``make ship``): put a
finished run's model into the package as the default model (``riskcvar.shipped``).

From ``RUN/checkpoints/last.ckpt`` it writes the checkpoint without its optimizer and loop
state (what deployment and ``riskcvar-eval`` read: the weights, the configs, the training
feature density, the calibration, the checksum over them), its ONNX exports for the model's own
grid and the paper's 400 x 400 cells of 0.1 m (each checked against eager PyTorch), and
``card.json``: the files with their SHA-256, the command, data, seed and fitting time, the
run's per-alpha judge tables on the held-out worlds and the random split, and the model's
figures on ``data=tiny``'s held-out worlds (``tiny_figures``), which ``tests/test_shipped.py``
regenerates on any machine (a slow test) to check that the shipped file still gives them. The
docs' model card reads ``OUT/tables/model-card.md`` (``make docs-results``).

``--fallback RULE`` (with a run, or alone onto the model shipped already) ships the label-free
fallback rule that the commands apply by default
(``riskcvar.deploy.deployed_rule.default_rule``): ``make ship`` takes ``make sweep``'s, fitted
on the joint score over its six runs (``logs/sweeps/ood/report/fallback/rule_all.json``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import pandas as pd
import torch
from omegaconf import OmegaConf

from riskcvar.cli import configure_logging, run_command
from riskcvar.conf_schemas import compose_config
from riskcvar.deploy.onnx_file import export_checkpoint
from riskcvar.deploy.predictor import load_checkpoint
from riskcvar.evaluate import pooled
from riskcvar.fallback import load_rule
from riskcvar.grid import GridSpec
from riskcvar.io.files import atomic_path, atomic_write_text
from riskcvar.judge import BAR_RANGE
from riskcvar.models.checksum import verify_checkpoint
from riskcvar.models.metadata import CKPT_CALIBRATION, CKPT_CHECKSUM, CKPT_DENSITY
from riskcvar.report.headline import per_alpha
from riskcvar.report.runs import collect
from riskcvar.shipped import CARD, CHECKPOINT, RULE, SHIPPED

#: the checkpoint entries shipped (Lightning's own bookkeeping kept so riskcvar-eval loads it)
KEPT = ("epoch", "global_step", "pytorch-lightning_version", "state_dict", "hparams_name",
        "hyper_parameters", CKPT_CHECKSUM, CKPT_DENSITY, CKPT_CALIBRATION)  # fmt: skip
#: the grids an ONNX export is shipped for besides the model's own: the paper's
PAPER_GRID = GridSpec(400, 0.1)
#: the tiny check: the largest |difference| accepted between the card's data=tiny figures and
#: a fresh run's. On one machine a repeat gives the same figures to 1e-6; this covers other
#: CPU kernels and thread counts (float32 sums in another order), not another model.
TINY_TOLERANCE = 0.005
TINY_FIGURES = ("fz_skill", "var_oracle_mae", "cvar_oracle_mae", "implied_alpha_rand")


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def slim_checkpoint(src: Path, dst: Path) -> dict[str, Any]:
    """``src`` without the optimizer, scheduler, loop and callback state, verified, at ``dst``."""
    ckpt = torch.load(src, map_location="cpu", weights_only=True)
    verify_checkpoint(src, ckpt)
    slim = {k: ckpt[k] for k in KEPT if k in ckpt}
    with atomic_path(dst) as tmp:
        torch.save(slim, tmp)
    verify_checkpoint(dst, torch.load(dst, map_location="cpu", weights_only=True))
    return slim


def tiny_figures(checkpoint: Path, work: Path) -> pd.DataFrame:
    """The checkpoint's figures on the held-out worlds of ``data=tiny`` (generated at
    ``work/tiny``, seeded, 32 x 32 cells): per method (model, handcrafted) and alpha 0.1..0.9,
    ``TINY_FIGURES`` pooled over the samples, as ``riskcvar-eval`` tests it."""
    from riskcvar.commands.eval import with_checkpoint_model
    from riskcvar.data.generate import generate
    from riskcvar.job import run

    root = work / "tiny"
    if not (root / "dataset.yaml").is_file():
        generate(compose_config("generate", ["data=tiny", f"data.root={root}"]).data,
                 progress=False)  # fmt: skip
    cfg = compose_config("eval", [
        f"ckpt_path={checkpoint}", "data=tiny", f"data.root={root}",
        "data.generate_if_missing=false",
        f"paths.output_dir={work / 'eval'}", "logger=none", "trainer.enable_progress_bar=false",
        "~callbacks.progress_bar", "threads=1",
    ])  # fmt: skip
    rows = run(with_checkpoint_model(cfg))
    table = pooled(rows[rows["split"] == "worlds"], ["method", "alpha"])
    table = table[table["alpha"].between(*BAR_RANGE)]
    return table[["method", "alpha", *TINY_FIGURES]].reset_index(drop=True)


def run_info(run: Path) -> dict[str, Any]:
    """What made ``run``: its run.json, data, and the overrides of its command."""
    info = json.loads((run / "run.json").read_text())
    cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
    overrides = OmegaConf.load(run / ".hydra" / "overrides.yaml")
    return {
        "model": info.get("model_name"),
        "loss": info.get("loss_name"),
        "seed": info.get("seed"),
        "data": str(cfg.data.name),
        "epochs": int(cfg.trainer.max_epochs),
        "fit_minutes": round(float(info.get("fit_seconds", float("nan"))) / 60, 1),
        "global_step": info.get("global_step"),
        "overrides": [str(o) for o in overrides],
        "run": run.name,
    }


def card_markdown(card: dict[str, Any]) -> str:
    """The docs' model card table: what made it, the files, and its per-alpha tables."""
    grids = ", ".join(f"`{n}` ({g['size']} x {g['size']} cells of {g['resolution']:g} m)"
                      for n, g in card["onnx"].items())  # fmt: skip
    lines = [
        f"Written by `make ship` from the run `{card['run']}` (`riskcvar-train "
        f"{' '.join(o for o in card['overrides'] if 'progress_bar' not in o)}`, data="
        f"{card['data']}), {card['epochs']} epochs, seed {card['seed']}, fitted in "
        f"{card['fit_minutes']:g} min.",
        "",
        f"* Files: `{card['checkpoint']}` ({card['sizes'][card['checkpoint']] // 1000} kB) and "
        f"its ONNX exports {grids}; weights checksum `{card['weights_sha256'][:16]}...`.",
    ]
    if "fallback" in card:
        lines.append(f"* Fallback rule the commands apply by default: `{card['fallback']['file']}` "
                     f"({card['fallback']['source']}).")  # fmt: skip
    for split, title in (("worlds", "Held-out worlds"), ("id", "Random split's test")):
        if split in card["tables"]:
            lines += ["", f"{title}:", "", card["tables"][split]]
    return "\n".join(lines)


def ship(run: Path, out: Path = SHIPPED) -> dict[str, Any]:
    """Ship ``run``'s ``last.ckpt`` into ``out``; returns the card."""
    src = run / "checkpoints" / "last.ckpt"
    if not src.is_file():
        raise FileNotFoundError(f"no checkpoint at {src}: ship a finished run")
    out.mkdir(parents=True, exist_ok=True)
    slim = slim_checkpoint(src, out / CHECKPOINT)
    g = load_checkpoint(out / CHECKPOINT).mapping.grid
    onnx = {"default.onnx": g}
    if (g.size, g.resolution) != (PAPER_GRID.size, PAPER_GRID.resolution):
        onnx[f"default_{PAPER_GRID.size}.onnx"] = PAPER_GRID
    for name, grid in onnx.items():
        export_checkpoint(out / CHECKPOINT, out / name, grid_size=grid.size,
                          resolution=grid.resolution)  # fmt: skip
    rows = collect(run)
    tables = {split: per_alpha(rows, split).to_markdown(index=False)
              for split in ("worlds", "id") if split in set(rows["split"])}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="ship_") as tmp:
        tiny = tiny_figures(out / CHECKPOINT, Path(tmp))
    files = [CHECKPOINT, *onnx]
    card = {
        **run_info(run),
        "grid": {"size": g.size, "resolution": g.resolution},
        "checkpoint": CHECKPOINT,
        "onnx": {n: {"size": x.size, "resolution": x.resolution} for n, x in onnx.items()},
        "weights_sha256": slim.get(CKPT_CHECKSUM),
        "sha256": {n: sha256(out / n) for n in files},
        "sizes": {n: (out / n).stat().st_size for n in files},
        "tables": tables,
        "tiny": {"tolerance": TINY_TOLERANCE, "rows": tiny.to_dict(orient="records")},
    }
    if (out / RULE).is_file():  # a rule shipped before stays, named in the new card
        card["fallback"] = rule_entry(out)
    write_card(out, card)
    return card


def write_card(out: Path, card: dict[str, Any]) -> None:
    """The card in ``out`` (``CARD``) and its table for the docs (``tables/model-card.md``)."""
    atomic_write_text(out / CARD, json.dumps(card, indent=1) + "\n")
    atomic_write_text(out / "tables" / "model-card.md", card_markdown(card) + "\n")


def rule_entry(out: Path) -> dict[str, str]:
    """The card's entry of the fallback rule shipped in ``out`` (checked): file, source, digest."""
    return {"file": RULE, "source": load_rule(out / RULE).source, "sha256": sha256(out / RULE)}


def ship_rule(rule: Path, out: Path = SHIPPED) -> dict[str, Any]:
    """Ship the fallback rule file ``rule`` (checked) beside the model shipped in ``out``, as
    ``riskcvar.shipped.RULE``, and name it in the card; returns the card."""
    if not (out / CARD).is_file():
        raise FileNotFoundError(f"no model is shipped in {out} (no {CARD}): ship a run first")
    info = json.loads((out / CARD).read_text())
    load_rule(rule).save(out / RULE)
    info["fallback"] = rule_entry(out)
    write_card(out, info)
    return info


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="riskcvar-ship", description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, nargs="?", help="a finished training run directory")
    p.add_argument("--out", type=Path, default=SHIPPED, help=f"default {SHIPPED}")
    p.add_argument(
        "--fallback",
        type=Path,
        metavar="RULE",
        help="also ship this fallback rule (riskcvar-fallback's) as the default",
    )
    args = p.parse_args(argv)
    configure_logging(False, p.prog)
    if args.run is None and args.fallback is None:
        p.error("give a run to ship, --fallback RULE, or both")

    def go() -> None:
        if args.run is not None:
            card = ship(args.run, args.out)
            print(card_markdown(card))
            print(f"-> {args.out}: " + ", ".join(card["sha256"]))
        if args.fallback is not None:
            card = ship_rule(args.fallback, args.out)
            print(f"-> {args.out / RULE}: the fallback rule ({card['fallback']['source']})")

    return run_command(p.prog, go, [x for x in (args.run, args.fallback) if x is not None])


if __name__ == "__main__":
    sys.exit(main())
