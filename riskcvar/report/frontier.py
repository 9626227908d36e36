"""The accuracy-latency frontier of trained costmap models, with the handcrafted costmap as a
point of its own: one command, one table, one figure.

Accuracy comes from each run's test (``metrics.parquet``), pooled over the held-out worlds
(``worlds``) and the random split's test (``id``): oracle VaR / CVaR error against the K
draws' per-cell risk (mean over alpha 0.1..0.9, and at 0.1 and 0.9), the joint (VaR, CVaR)
score's skill and the largest |randomized implied alpha - alpha|. Latency is measured here, in
one run, at the paper's 400 x 400 grid (0.1 m) on the two real KITTI scans of
``tests/fixtures/kitti``, batch 1: each network in eager PyTorch and onnxruntime, and the
handcrafted costmap (mu, sigma, Gaussian CVaR) in the same rounds, so slow spells of this
shared machine hit them alike. A model that reads the handcrafted mu and sigma
(``handcrafted_inputs``) must run the handcrafted costmap first: its pipeline time is the sum.

    riskcvar-report --frontier logs/abl/* [--repeats 20] [--out outputs/frontier]
    riskcvar-report --frontier logs/abl/* --accuracy-only    # no timing: the tables only

``per_alpha.md`` holds, per run and split, the model's and the handcrafted baseline's errors
alpha by alpha beside the oracle's noise.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from riskcvar.channels import with_handcrafted
from riskcvar.cost import CostConfig, costmap
from riskcvar.cost.robot import with_kitti_sensor
from riskcvar.deploy.predictor import load_checkpoint
from riskcvar.deploy.runtime import keep_freed_memory
from riskcvar.evaluate import pooled
from riskcvar.grid import GridSpec
from riskcvar.io.files import atomic_path, atomic_write_text
from riskcvar.io.pointcloud import to_robot_frame
from riskcvar.io.readers import KITTI_SENSOR_HEIGHT, read_points
from riskcvar.mapping import MappingConfig, build_map
from riskcvar.models.onnx import export_onnx, onnx_session, run_onnx

#: the checkout's two real KITTI scans (not in an installed package)
KITTI_SCANS = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "kitti"
GRID = GridSpec(400, 0.1)
#: the speed bar: the learned costmap at most this share of the handcrafted costmap's time
SPEED_SHARE = 0.25
SPLITS = ("worlds", "id")
#: the per-alpha table's metrics and their column names
PER_ALPHA_METRICS = {"var_oracle_mae": "VaR error", "cvar_oracle_mae": "CVaR error",
                     "fz_skill": "joint skill", "implied_alpha_rand": "implied alpha"}  # fmt: skip


def accuracy(run_dir: Path) -> dict[str, float]:
    """Pooled test figures of a run's model and of the handcrafted baseline, per split."""
    rows = pd.read_parquet(run_dir / "metrics.parquet")
    table = pooled(rows, ["split", "method", "alpha"])
    table = table[(table["alpha"] > 0.1 - 1e-9) & (table["alpha"] < 0.9 + 1e-9)]
    out: dict[str, float] = {}
    for (split, method), part in table.groupby(["split", "method"]):
        if split not in SPLITS:
            continue
        part = part.set_index("alpha")
        at = {a: part.loc[np.isclose(part.index, a)].iloc[0] for a in (0.1, 0.9)}
        key = f"{split}/{method}"
        for m in ("var_oracle_mae", "cvar_oracle_mae"):
            out[f"{key}/{m}"] = float(part[m].mean())
            out[f"{key}/{m}@0.1"] = float(at[0.1][m])
            out[f"{key}/{m}@0.9"] = float(at[0.9][m])
        out[f"{key}/fz_skill"] = float(part["fz_skill"].mean())
        out[f"{key}/calibration"] = float((part["implied_alpha_rand"] - part.index).abs().max())
    return out


def kitti_inputs(scans: list[Path] | None = None) -> list[tuple[object, CostConfig]]:
    """KITTI scans (default the checkout's two real ones, ``KITTI_SCANS``) mapped at 400 x 400,
    with the KITTI sensor's cost config."""
    cost = CostConfig(robot=with_kitti_sensor(CostConfig().robot))
    mapping = MappingConfig(grid=GRID)
    out = []
    scans = scans or sorted(KITTI_SCANS.glob("*.bin"))
    if not scans:
        raise FileNotFoundError(f"no KITTI scans to time on in {KITTI_SCANS}: give --scans")
    for path in scans:
        cloud = to_robot_frame(read_points(path), base_height=KITTI_SENSOR_HEIGHT)
        out.append((build_map(cloud, mapping, 0.05, voxels=False), cost))
    return out


def latencies(run_dirs: list[Path], repeats: int, scans: list[Path] | None = None) -> pd.DataFrame:
    """ms per call (median over ``repeats`` rounds): handcrafted, and per model its network
    in eager PyTorch and onnxruntime, one after another in every round."""
    maps = kitti_inputs(scans)
    alpha = torch.full((1, 1, *GRID.shape), 0.9)
    nets = {d.name: load_checkpoint(d / "checkpoints" / "last.ckpt").net for d in run_dirs}
    times: dict[str, list[float]] = {"handcrafted": []}
    with tempfile.TemporaryDirectory() as tmp:
        sessions = {}
        prod, cost = maps[0]
        base = costmap(prod.elevation, prod.obstacles, cost)  # the export examples' inputs
        for name, net in nets.items():
            example = _inputs(net, prod, base, alpha)
            sessions[name] = onnx_session(export_onnx(net, Path(tmp) / f"{name}.onnx", example))
            times[f"{name} eager"], times[f"{name} onnxruntime"] = [], []
        for i in tqdm(range(repeats + 1), desc="timing rounds", leave=False):
            prod, cost = maps[i % len(maps)]
            t = time.perf_counter()
            base = costmap(prod.elevation, prod.obstacles, cost)
            base.cvar(0.9)
            lap = {"handcrafted": _ms(t)}
            for name, net in nets.items():
                inputs = _inputs(net, prod, base, alpha)
                t = time.perf_counter()
                with torch.no_grad():
                    net.var_cvar(*inputs)
                lap[f"{name} eager"] = _ms(t)
                t = time.perf_counter()
                run_onnx(sessions[name], inputs)
                lap[f"{name} onnxruntime"] = _ms(t)
            if i:  # the first round warms up
                for k, v in lap.items():
                    times[k].append(v)
    rows = []
    hand = statistics.median(times["handcrafted"])
    for name, net in nets.items():
        extra = hand if net.handcrafted_inputs else 0.0
        rows.append({
            "run": name, "handcrafted_inputs": net.handcrafted_inputs,
            "parameters": sum(p.numel() for p in net.parameters()),
            "eager_ms": statistics.median(times[f"{name} eager"]) + extra,
            "onnx_ms": statistics.median(times[f"{name} onnxruntime"]) + extra,
            "network_onnx_ms": statistics.median(times[f"{name} onnxruntime"]),
            "handcrafted_ms": hand,
        })  # fmt: skip
    return pd.DataFrame(rows)


def _inputs(net, prod, base, alpha) -> tuple[torch.Tensor, ...]:
    features = prod.features
    if net.handcrafted_inputs:
        components = base.component_stack() if net.handcrafted_components else None
        features = with_handcrafted(features, base.mu[None], base.sigma[None], components)
    mask = prod.elevation.known.astype(np.float32)[None, None]
    return torch.from_numpy(np.ascontiguousarray(features))[None], torch.from_numpy(mask), alpha


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def per_alpha(run_dir: Path, split: str = "worlds") -> pd.DataFrame:
    """Alpha by alpha (0.1..0.9) on ``split``: the model's and the handcrafted baseline's oracle
    VaR / CVaR errors beside the oracle's own noise, the randomized implied alpha and the
    joint score's skill -- where the model beats the baseline and where not."""
    rows = pd.read_parquet(run_dir / "metrics.parquet")
    if split not in set(rows["split"]):
        raise ValueError(f"{run_dir}: no {split!r} split in its metrics.parquet")
    table = pooled(rows[rows["split"] == split], ["method", "alpha"])
    table = table[(table["alpha"] > 0.1 - 1e-9) & (table["alpha"] < 0.9 + 1e-9)]
    wide = table.pivot(index="alpha", columns="method")
    out = pd.DataFrame(index=wide.index)
    for metric, name in PER_ALPHA_METRICS.items():
        for method in ("handcrafted", "model"):
            out[f"{name} {method}"] = wide[(metric, method)]
    out["oracle noise VaR"] = wide[("var_oracle_noise", "model")]
    out["oracle noise CVaR"] = wide[("cvar_oracle_noise", "model")]
    return out.reset_index()


def _splits(run_dir: Path) -> list[str]:
    """The splits of ``SPLITS`` a run was tested on."""
    present = set(pd.read_parquet(run_dir / "metrics.parquet", columns=["split"])["split"])
    return [s for s in SPLITS if s in present]


def frontier(
    run_dirs: list[Path], repeats: int | None, scans: list[Path] | None = None
) -> pd.DataFrame:
    """One row per run (and one for the handcrafted costmap): accuracy and, unless
    ``repeats`` is None, latency."""
    lat = latencies(run_dirs, repeats, scans).set_index("run") if repeats is not None else None
    rows, hand = [], {}
    for d in run_dirs:
        acc = accuracy(d)
        rows.append(
            {
                "method": d.name,
                **(lat.loc[d.name].to_dict() if lat is not None else {}),
                **{k.replace("/model", ""): v for k, v in acc.items() if "/model/" in k},
            }
        )
        hand = hand or {k.replace("/handcrafted", ""): v for k, v in acc.items()
                        if "/handcrafted/" in k}  # fmt: skip
    if lat is None:
        return pd.DataFrame([*rows, {"method": "handcrafted", **hand}])
    ms = float(lat["handcrafted_ms"].iloc[0])
    rows.append({"method": "handcrafted", "eager_ms": ms, "onnx_ms": ms, "handcrafted_ms": ms,
                 **hand})  # fmt: skip
    out = pd.DataFrame(rows)
    bar = (out["onnx_ms"] <= SPEED_SHARE * out["handcrafted_ms"]).astype(object)
    out["speed_bar"] = bar.where(out["method"] != "handcrafted", None)  # the bar is its share
    return out


def figure(table: pd.DataFrame, path: Path) -> None:
    """Oracle VaR and CVaR error (held-out worlds, else the random split's test) against
    onnxruntime ms per method."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    ms = float(table["handcrafted_ms"].iloc[0])
    split = next(s for s in SPLITS if f"{s}/var_oracle_mae" in table)
    for ax, metric in zip(axes, ("var_oracle_mae", "cvar_oracle_mae"), strict=True):
        for _, r in table.iterrows():
            hand = r["method"] == "handcrafted"
            ax.plot(r["onnx_ms"], r[f"{split}/{metric}"], "s" if hand else "o",
                    c="k" if hand else None, ms=8)  # fmt: skip
            ax.annotate(r["method"], (r["onnx_ms"], r[f"{split}/{metric}"]), fontsize=8,
                        xytext=(4, 4), textcoords="offset points")  # fmt: skip
        ax.axvline(SPEED_SHARE * ms, c="0.5", ls=":", lw=1)
        ax.text(SPEED_SHARE * ms, ax.get_ylim()[1], " speed bar (1/4 handcrafted)", fontsize=7,
                va="top", color="0.4")  # fmt: skip
        ax.set_xscale("log")
        ax.set_xlabel("ms per 400 x 400 costmap (onnxruntime; + handcrafted where it is input)")
        ax.set_ylabel(f"{metric.split('_')[0].upper()} error vs the K draws, mean 0.1..0.9")
        ax.set_title(f"{split} test: {metric}")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def write_frontier(
    runs: list[Path], out: Path, repeats: int | None, scans: list[Path] | None = None
) -> pd.DataFrame:
    """The frontier of ``runs`` (directories with a ``metrics.parquet``) into ``out``:
    ``frontier.md`` / ``.csv``, ``per_alpha.md`` and, unless ``repeats`` is None (accuracy
    only), ``frontier.png``, timed on ``scans`` (KITTI ``.bin``; default the checkout's two)."""
    runs = [d for d in runs if (d / "metrics.parquet").is_file()]
    if not runs:
        raise FileNotFoundError("no run directory with a metrics.parquet among the arguments")
    keep_freed_memory()
    table = frontier(runs, repeats, scans)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "frontier.csv") as tmp:
        table.to_csv(tmp, index=False)
    cols = ["method", "parameters", "onnx_ms", "eager_ms", "speed_bar"]
    for split in SPLITS:
        cols += [f"{split}/{m}" for m in ("var_oracle_mae", "var_oracle_mae@0.1",
                 "var_oracle_mae@0.9", "cvar_oracle_mae", "cvar_oracle_mae@0.1",
                 "cvar_oracle_mae@0.9", "fz_skill", "calibration")]  # fmt: skip
    text = table[[c for c in cols if c in table]].to_markdown(index=False, floatfmt=".3f")
    atomic_write_text(out / "frontier.md", text + "\n")
    alphas = "\n\n".join(f"{d.name}, {split}:\n\n" + per_alpha(d, split).to_markdown(
        index=False, floatfmt=".3f") for d in runs for split in _splits(d))  # fmt: skip
    atomic_write_text(out / "per_alpha.md", alphas + "\n")
    if repeats is None:
        print(text, alphas, f"-> {out}/frontier.md, per_alpha.md", sep="\n\n")
        return table
    figure(table, out / "frontier.png")
    print(f"400 x 400, batch 1, {os.cpu_count()} cores (load {os.getloadavg()[0]:.1f}), "
          f"{torch.get_num_threads()} threads; handcrafted {table['handcrafted_ms'].iloc[0]:.1f} "
          f"ms in the same rounds\n")  # fmt: skip
    print(text)
    print(f"\n-> {out}/frontier.md, per_alpha.md, frontier.png, frontier.csv")
    return table
