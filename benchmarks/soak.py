"""The stream over a long run: memory and rate over time.

    python -m benchmarks.soak [--minutes 30] [--clouds 20000] [--block 500] [--model M]

A simulated robot log is written once as a ROS 2 bag (``riskcvar.sim.bag``, a VLP-16 at 10 Hz)
and streamed again and again, pass after pass, through ``riskcvar.deploy.stream``'s pipeline as
``riskcvar-stream`` runs it (reading the bag's windows, mapping, the network at alpha 0.9, the
default fallback blend where the model allows it, an npz per costmap: 50 file names written over
and over, atomically), until ``--minutes`` or ``--clouds``. The model is ``--model`` or, by
default, the shipped one (make train's freshly initialised where none is shipped), on its own
grid, 160 x 160 cells of 0.25 m. Every ``--block`` clouds it records the rate of the block, the
process's CPU time per cloud (all threads), its resident memory (``VmRSS``), the machine's load
average and a host probe (``probe``, a fixed piece of work timed ``PROBES`` times a block). At
the end it prints that table and the verdict against the limits -- RSS growth after the warm-up
block under ``RSS_LIMIT_MB``, the rate's drift under ``DRIFT_LIMIT`` -- and writes
``outputs/soak/soak.csv``, ``soak_race.csv``, ``soak.png`` and the docs' table
``tables/soak.md`` (``--rejudge`` writes the last two again from the csv files, with no new
run).

Before and after the soak, its stream is raced against fresh processes (``--rounds`` rounds of
``--compare`` clouds, ``python -m benchmarks.soak --fresh``): a block of the soak's stream and
a fresh process's block, one after the other, the order swapped every round. Minutes apart on
the same host, the two see the same host speed, which the first and last blocks, twenty
minutes apart, do not. The drift is the median soak / fresh rate ratio after the soak over the
same before it: the ratio before takes out whatever makes the soak's process differ from a
fresh one besides its age (it simulated the log first). Printed beside it, for reading: the
last block's rate against the first steady one's (the verdict of a run recorded with no
rounds), the least-squares trends of rate and CPU time, and the rate times the probe's time,
which cancels the host's speed only where the probe and the stream slow alike.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from benchmarks.common import machine_line
from benchmarks.stream import checkpoint_of, predictor
from riskcvar.cost import CostConfig
from riskcvar.deploy.deployed_rule import deployed_rule
from riskcvar.deploy.stream import CostmapStream, stream_samples
from riskcvar.deploy.stream_inputs import Sample, bag_samples
from riskcvar.grid import GridSpec
from riskcvar.io.files import atomic_path, atomic_write_text, save_figure
from riskcvar.io.rosbag import BagLog
from riskcvar.sim.bag import simulated_log, write_bag

#: The limits: RSS growth after the warm-up block, and the rate's drift over the run.
RSS_LIMIT_MB, DRIFT_LIMIT = 50.0, 0.10
#: npz names written over and over (atomic replacement of an existing file, at sensor rate).
NAMES = 50
#: Host-speed probes per block: fixed work timed in the thread that feeds the stream.
PROBES = 10
#: Clouds a fresh process streams untimed before its timed block (compilation, first runs).
FRESH_WARMUP = 30
#: ``soak_race.csv``'s columns: one row per phase (start, end), round and side (soak, fresh).
RACE_COLUMNS = ["phase", "round", "side", "clouds", "load", "rate_hz", "cpu_ms", "rss_mb"]
_PROBE_RNG = np.random.default_rng(0)
_PROBE_M = _PROBE_RNG.standard_normal((192, 192)).astype(np.float32) / 14
_PROBE_V = _PROBE_RNG.standard_normal(1 << 17)


def rss_mb() -> float:
    """This process's resident memory (MB), from /proc."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def probe() -> float:
    """Seconds of a fixed piece of work (a chain of 192 x 192 matrix products and a sort of
    2^17 numbers, ~10 ms). The stream's work per cloud is fixed too, so on a shared host whose
    speed changes (other tenants, clock) the rate times the probe's time cancels that change
    and keeps what the stream itself does over time."""
    t0 = time.perf_counter()
    m = _PROBE_M
    for _ in range(8):
        m = np.tanh(m @ _PROBE_M)
    np.sort(_PROBE_V + float(m[0, 0]))
    return time.perf_counter() - t0


def windows(bag: Path) -> Iterator[Sample]:
    """The bag's windows, pass after pass without end, renamed to ``NAMES`` names."""
    names = itertools.cycle([f"c{i:02d}" for i in range(NAMES)])
    while True:
        with BagLog(bag) as run:
            for sample in bag_samples(run):
                yield replace(sample, name=next(names))


def passes(bag: Path, clouds: int, seconds: float, block: int, log: list) -> Iterator[Sample]:
    """``windows`` until ``clouds`` or ``seconds``; every ``block`` samples a row (samples,
    elapsed s, process CPU s, RSS MB, load, the block's mean ``probe`` ms) into ``log``,
    ``PROBES`` probes a block."""
    start, probes = time.perf_counter(), []
    every = max(1, block // PROBES)
    for i, sample in enumerate(windows(bag)):
        if i % block == 0:
            log.append((i, time.perf_counter() - start, time.process_time(), rss_mb(),
                        os.getloadavg()[0],
                        1e3 * float(np.mean(probes)) if probes else np.nan))  # fmt: skip
            probes = []
        if i >= clouds or time.perf_counter() - start > seconds:
            return
        if i % every == 0:
            probes.append(probe())
        yield sample


def soak_stream(model: Path | None, workers: int, work: Path) -> tuple[CostmapStream, str]:
    """The stream ``riskcvar-stream`` runs on the model's own grid (160 x 160 cells of
    0.25 m): the network in onnxruntime at alpha 0.9 with the default fallback blend; and the
    model's name."""
    ckpt, name = checkpoint_of(model, GridSpec())
    pred = predictor(ckpt, "onnxruntime", work, max(1, (os.cpu_count() or 1) // workers))
    return CostmapStream(pred, 0.9, cost=CostConfig(), fallback=deployed_rule(pred)), name


def timed_block(stream: CostmapStream, bag: Path, clouds: int, out: Path, workers: int) -> dict:
    """``clouds`` of the bag's windows through the stream's pipeline, from an empty pipeline
    to the last file written: the rate (Hz, wall clock), the process's CPU time per cloud
    (ms, all threads) and its RSS at the end (MB)."""
    t0, c0 = time.perf_counter(), time.process_time()
    stream_samples(stream, itertools.islice(windows(bag), clouds), out=out, workers=workers,
                   progress=False)  # fmt: skip
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"rate_hz": clouds / wall, "cpu_ms": 1e3 * cpu / clouds, "rss_mb": rss_mb()}


def fresh_block(bag: Path, clouds: int, model: Path | None, workers: int) -> dict:
    """``timed_block`` in a fresh process (``--fresh``), after its ``FRESH_WARMUP`` clouds."""
    cmd = [sys.executable, "-m", "benchmarks.soak", "--fresh", str(clouds), "--bag", str(bag),
           "--workers", str(workers), *(["--model", str(model)] if model else [])]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"the fresh stream failed (rc {done.returncode}): {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def race_fresh(stream: CostmapStream, bag: Path, args: argparse.Namespace, out: Path,
         phase: str) -> pd.DataFrame:  # fmt: skip
    """``args.rounds`` rounds of a block of ``stream`` (the soak's) and a fresh process's,
    ``args.compare`` clouds each, the order swapped every round so that a steady change of
    the host's speed favours neither: one row per round and side, labelled ``phase``."""
    rows = []
    for r in range(args.rounds):
        for side in ("soak", "fresh") if r % 2 == 0 else ("fresh", "soak"):
            if side == "soak":
                res = timed_block(stream, bag, args.compare, out, args.workers)
            else:
                res = fresh_block(bag, args.compare, args.model, args.workers)
            rows.append({"phase": phase, "round": r, "side": side, "clouds": args.compare,
                         "load": os.getloadavg()[0], **res})  # fmt: skip
    return pd.DataFrame(rows, columns=RACE_COLUMNS)


def race_ratios(race: pd.DataFrame) -> pd.DataFrame:
    """Per phase and round, the soak stream's rate and CPU time per cloud over the fresh
    process's."""
    wide = race.pivot(index=["phase", "round"], columns="side", values=["rate_hz", "cpu_ms"])
    return pd.DataFrame(
        {
            "rate": wide["rate_hz"]["soak"] / wide["rate_hz"]["fresh"],
            "cpu": wide["cpu_ms"]["soak"] / wide["cpu_ms"]["fresh"],
        }
    )


def race_drift(race: pd.DataFrame) -> float:
    """The median soak / fresh rate ratio after the soak over the same before it, minus 1
    (after alone where the race has no start phase)."""
    median = race_ratios(race)["rate"].groupby(level="phase").median()
    return float(median["end"] / median.get("start", 1.0) - 1)


def _drift(values: pd.Series) -> float:
    """The last value against the first, as a fraction (0 with fewer than two)."""
    return float(values.iloc[-1] / values.iloc[0] - 1) if len(values) > 1 else 0.0


def _trend(table: pd.DataFrame, column: str) -> float:
    """The least-squares line of ``column`` against time over the rows, its change from the
    first row's time to the last as a fraction of its mean (0 with fewer than three)."""
    rows = table[["seconds", column]].dropna()
    if len(rows) < 3:
        return 0.0
    slope = np.polyfit(rows["seconds"], rows[column], 1)[0]
    return float(slope * (rows["seconds"].iloc[-1] - rows["seconds"].iloc[0]) / rows[column].mean())


def verdict(
    table: pd.DataFrame, race: pd.DataFrame | None = None
) -> tuple[float, float, list[str]]:
    """RSS growth after the first (warm-up) block, the rate's drift and the lines saying
    whether each is within its limit; then, for reading them, the two blocks' CPU time per
    cloud and the trends of rate and CPU time. The drift is ``race_drift`` where ``race``
    (``soak_race.csv``) has rounds, else the last block's rate against the first steady
    one's."""
    after = table.iloc[1:]  # row i holds the block that ends there: row 1 the warm-up block
    growth = float(after["rss_mb"].max() - table["rss_mb"].iloc[1]) if len(after) else 0.0
    steady = table.iloc[2:]
    rates = steady["rate_hz"].dropna()
    two_blocks = _drift(rates)
    cpu = steady["cpu_ms"].dropna()
    raced = race is not None and len(race) > 0
    drift = race_drift(race) if raced else two_blocks
    within = "within" if abs(drift) < DRIFT_LIMIT else "NOT within"
    lines = [
        f"RSS growth after the warm-up block: {growth:.1f} MB (limit {RSS_LIMIT_MB:g}): "
        + ("within" if growth < RSS_LIMIT_MB else "NOT within"),
        *(_raced(race, drift, within) if raced else []),
        f"rate drift, last block against the first steady one: {two_blocks:+.1%}"
        + ("" if raced else f" (limit {DRIFT_LIMIT:.0%}): {within}"),
        f"CPU time per cloud, the same two blocks: {cpu.iloc[0] if len(cpu) else np.nan:.1f}"
        f" -> {cpu.iloc[-1] if len(cpu) else np.nan:.1f} ms ({_drift(cpu):+.1%})",
        f"least-squares trend over the steady blocks, first to last: rate "
        f"{_trend(steady, 'rate_hz'):+.1%}, CPU time per cloud {_trend(steady, 'cpu_ms'):+.1%}",
        *_normalised(steady),
    ]
    return growth, abs(drift), lines


def _raced(race: pd.DataFrame, drift: float, within: str) -> list[str]:
    """The verdict's lines of the races: the drift, then per phase the soak / fresh ratios
    of rate and CPU time (median and range over the rounds) and the rounds' rates."""
    ratios = race_ratios(race) - 1
    rates = race.pivot(index=["phase", "round"], columns="side", values="rate_hz")
    n, clouds = ratios.loc["end"].shape[0], int(race["clouds"].iloc[0])
    lines = [
        f"rate drift, the soak's stream against fresh processes, after the soak over before "
        f"it ({n} rounds of {clouds} clouds a side each time): {drift:+.1%} (limit "
        f"{DRIFT_LIMIT:.0%}): {within}"
    ]
    for phase in ("start", "end"):
        if phase not in ratios.index.get_level_values("phase"):
            continue
        r, hz = ratios.loc[phase], rates.loc[phase]
        lines.append(
            f"{'before' if phase == 'start' else 'after'} the soak, soak / fresh: rate "
            f"{r['rate'].median():+.1%} ({r['rate'].min():+.1%} to {r['rate'].max():+.1%}), "
            f"CPU time per cloud {r['cpu'].median():+.1%} ({r['cpu'].min():+.1%} to "
            f"{r['cpu'].max():+.1%}), medians of the rounds; the rounds' rates, soak / fresh: "
            + ", ".join(
                f"{a:.2f} / {f:.2f} Hz" for a, f in zip(hz["soak"], hz["fresh"], strict=True)
            )
        )
    return lines


def _normalised(steady: pd.DataFrame) -> list[str]:
    """The rate times the host probe's time (which cancels the host's speed where the probe
    and the stream slow alike), the same two blocks and its trend; nothing for a run recorded
    without probes."""
    if "probe_ms" not in steady or steady["probe_ms"].isna().all():
        return []
    work = steady.assign(work=steady["rate_hz"] * steady["probe_ms"])
    return [
        f"host probe, the same two blocks: {work['probe_ms'].iloc[0]:.1f} -> "
        f"{work['probe_ms'].iloc[-1]:.1f} ms; rate x probe time: "
        f"{_drift(work['work'].dropna()):+.1%} the two blocks, {_trend(work, 'work'):+.1%} "
        "the trend"
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--clouds", type=int, default=20_000)
    p.add_argument("--block", type=int, default=500, help="clouds per row of the table")
    p.add_argument("--model", type=Path,
                   help="a checkpoint (default: the shipped one, else fresh weights)")  # fmt: skip
    p.add_argument("--workers", type=int, default=min(2, len(os.sched_getaffinity(0))))
    p.add_argument("--rounds", type=int, default=4,
                   help="rounds against fresh processes, before and after (0: none)")  # fmt: skip
    p.add_argument("--compare", type=int, default=300, help="clouds a side in each round")
    p.add_argument("--out", type=Path, default=Path("outputs/soak"))
    p.add_argument(
        "--rejudge",
        action="store_true",
        help="no new run: the verdict, figure and table again from OUT's csv files",
    )
    p.add_argument("--fresh", type=int, metavar="CLOUDS", help=argparse.SUPPRESS)
    p.add_argument("--bag", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.rounds < 0 or args.compare < 1:
        p.error(f"need --rounds >= 0 and --compare >= 1, got {args.rounds}, {args.compare}")
    if args.rejudge:
        head = json.loads((args.out / "soak.json").read_text())["head"]
        raced = args.out / "soak_race.csv"
        return write_outputs(pd.read_csv(args.out / "soak.csv"), head, args.out,
                             pd.read_csv(raced) if raced.exists() else None)  # fmt: skip
    if args.fresh is not None:
        return _fresh_main(args)
    log: list[tuple[int, float, float, float, float]] = []
    with tempfile.TemporaryDirectory(prefix="soak_") as tmp:
        work = Path(tmp)
        bag = write_bag(work / "run", simulated_log(end=8.0))
        stream, name = soak_stream(args.model, args.workers, work)
        timed_block(stream, bag, FRESH_WARMUP, work / "npz", args.workers)  # as a fresh one
        start = race_fresh(stream, bag, args, work / "npz", "start")
        before = len(stream.timer)
        samples = passes(bag, args.clouds, 60 * args.minutes, args.block, log)
        stream_samples(stream, samples, out=work / "npz", workers=args.workers,
                       desc="soak")  # fmt: skip
        soaked = len(stream.timer) - before
        races = pd.concat([start, race_fresh(stream, bag, args, work / "npz", "end")])
    rows = pd.DataFrame(log, columns=["clouds", "seconds", "cpu_s", "rss_mb", "load", "probe_ms"])
    rows["rate_hz"] = rows["clouds"].diff() / rows["seconds"].diff()
    rows["cpu_ms"] = 1e3 * rows["cpu_s"].diff() / rows["clouds"].diff()
    rows = rows.drop(columns="cpu_s")
    grid = GridSpec()
    head = (f"`python -m benchmarks.soak` (`make soak`): {soaked:,} clouds of a "
            f"simulated VLP-16 bag in {rows['seconds'].iloc[-1] / 60:.1f} min, {grid.size} x "
            f"{grid.size} cells, {name}, {args.workers} workers, npz written; then "
            f"{args.rounds} rounds of {args.compare} clouds against fresh processes before and "
            f"after; {machine_line()}")  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / "soak.csv") as tmp:
        rows.to_csv(tmp, index=False)
    with atomic_path(args.out / "soak_race.csv") as tmp:
        races.to_csv(tmp, index=False)
    atomic_write_text(args.out / "soak.json", json.dumps({"head": head}) + "\n")
    return write_outputs(rows, head, args.out, races)


def _fresh_main(args: argparse.Namespace) -> int:
    """``--fresh CLOUDS --bag BAG``: a fresh process's ``timed_block`` after its warm-up,
    printed as one JSON line (``fresh_block`` reads it)."""
    if args.bag is None or args.fresh < 1:
        raise SystemExit("--fresh CLOUDS (>= 1) needs --bag BAG")
    with tempfile.TemporaryDirectory(prefix="soak_fresh_") as tmp:
        work = Path(tmp)
        stream, _ = soak_stream(args.model, args.workers, work)
        timed_block(stream, args.bag, FRESH_WARMUP, work / "npz", args.workers)
        res = timed_block(stream, args.bag, args.fresh, work / "npz", args.workers)
    print(json.dumps(res))
    return 0


def write_outputs(
    rows: pd.DataFrame, head: str, out: Path, race: pd.DataFrame | None = None
) -> int:
    """The verdict, ``soak.png`` and ``tables/soak.md`` of a run's rows (``soak.csv``) and
    races against fresh processes (``soak_race.csv``), printed; 0 when both limits hold."""
    growth, drift, lines = verdict(rows, race)
    probed = "probe_ms" in rows and rows["probe_ms"].notna().any()
    raced = race is not None and len(race) > 0
    n = 3 + probed + raced
    fig, axes = plt.subplots(1, n, figsize=(4.5 * n, 3.5))
    a, b, c = axes[:3]
    a.plot(rows["seconds"] / 60, rows["rss_mb"], "o-")
    a.set(xlabel="minutes", ylabel="RSS (MB)", title="resident memory")
    b.plot(rows["seconds"] / 60, rows["rate_hz"], "o-")
    b.set(xlabel="minutes", ylabel="Hz (per block)", title="rate")
    c.plot(rows["seconds"] / 60, rows["cpu_ms"], "o-")
    c.set(xlabel="minutes", ylabel="ms per cloud (all threads)", title="CPU time per cloud")
    if probed:
        axes[3].plot(rows["seconds"] / 60, rows["probe_ms"], "o-")
        axes[3].set(xlabel="minutes", ylabel="ms (mean of the block)",
                    title="host probe: fixed work")  # fmt: skip
    if raced:
        ax = axes[-1]
        for (phase, side), runs in race.groupby(["phase", "side"], sort=False):
            ax.plot(runs["round"], runs["rate_hz"], "o-" if side == "soak" else "s--",
                    color="C0" if phase == "start" else "C1",
                    label=f"{side}, {'before' if phase == 'start' else 'after'}")  # fmt: skip
        ax.set(xlabel="round", ylabel="Hz (block of the round)",
               title="race: the soak's stream and fresh ones")  # fmt: skip
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "soak.png")
    plt.close(fig)
    table = rows.iloc[:: max(1, len(rows) // 12)].round(
        {"seconds": 0, "rss_mb": 1, "load": 1, "rate_hz": 2, "cpu_ms": 1, "probe_ms": 1}
    )
    text = (head + "\n\n" + table.to_markdown(index=False) + "\n\n"
            + "\n".join(f"* {ln}" for ln in lines))  # fmt: skip
    atomic_write_text(out / "tables" / "soak.md", text + "\n")
    print(text)
    return 0 if growth < RSS_LIMIT_MB and drift < DRIFT_LIMIT else 1


if __name__ == "__main__":
    sys.exit(main())
