"""Costmaps at sensor rate: the model loaded once, then one costmap per cloud.

Python (``CostmapStream``; ``riskcvar-costmap`` pays ~2.5 s of imports and the model's load on
every call, a stream pays them once)::

    from riskcvar.deploy.sources import SensorPose
    from riskcvar.deploy.stream import CostmapStream

    stream = CostmapStream("model.onnx", alpha=0.9)  # a .ckpt works too
    for t, cloud in scans:  # PointClouds in the sensor's frame
        result = stream(cloud, sensor_pose=SensorPose(z=0.6), time=t)  # a RiskCostmap
        # or several alphas of the cloud, mapped once: a list of RiskCostmaps
        # results = stream.costmaps(cloud, SensorPose(z=0.6), alphas=[0.5, 0.9], time=t)
    print(stream.timer.report())  # steady-state rate and per-stage times

The command over a directory of scans or a bag's whole time range is ``riskcvar-stream``
(``riskcvar.commands.stream``; its inputs in ``riskcvar.deploy.stream_inputs``).
"""

from __future__ import annotations

import functools
import logging
import math
import os
from collections import deque
from collections.abc import Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from time import perf_counter, process_time
from typing import Any

import numpy as np

from riskcvar.alpha import parse_alpha
from riskcvar.calibrate import Calibration, load_calibration
from riskcvar.cost import CostConfig
from riskcvar.deploy.output import check_alphas, npz_names, save
from riskcvar.deploy.predictor import Predictor, load_predictor
from riskcvar.deploy.result import RiskCostmap
from riskcvar.deploy.risk_maps import risk_costmaps
from riskcvar.deploy.ros_out import CostmapBagWriter
from riskcvar.deploy.runtime import (
    keep_freed_memory,
    single_threaded_blas,
)
from riskcvar.deploy.sources import (
    SelfBox,
    SensorPose,
    drop_origin,
    drop_record,
    drop_self,
)
from riskcvar.deploy.stream_inputs import Sample, prefetched
from riskcvar.fallback import FallbackRule, load_rule
from riskcvar.io.bounds import check_cloud
from riskcvar.io.pointcloud import PointCloud, aggregate
from riskcvar.mapping import MappingConfig

log = logging.getLogger("riskcvar.deploy")

#: The stages a sample's time is split into, in pipeline order (``build_map``'s own five, the
#: handcrafted costmap, the network, and the command's reading and writing).
STAGES = ("read", "prepare", "segmentation", "elevation", "features", "voxels", "handcrafted",
          "network", "write")  # fmt: skip
#: What "mapping + learned costmap" is: every stage but reading and writing.
COMPUTE_STAGES = STAGES[1:-1]
#: Samples left out of the steady state: the first passes allocate and warm the caches.
WARMUP = 3


class StageTimer:
    """Per-stage times of the samples, and the wall clock and the process's CPU time (all
    threads) at each sample's end, in constant memory (running sums: a stream runs for hours).
    The steady state leaves out the first ``warmup`` samples; its rate counts the wall time
    between sample ends, so work that overlaps (reading in another thread) is not counted
    twice. The CPU time per sample is the steadier figure on a shared machine: it bounds what
    an idle one would do (``cpu_bound_hz``)."""

    def __init__(self, warmup: int = WARMUP) -> None:
        if warmup < 0:
            raise ValueError(f"warmup must be >= 0, got {warmup}")
        self.warmup, self.n = warmup, 0
        self.start, self.cpu_start = perf_counter(), process_time()
        self._first: tuple[float, float] | None = None  # wall, CPU at the last warm-up end
        self._last = (self.start, self.cpu_start)
        keys = (*STAGES, "compute", "total")
        self._all = dict.fromkeys(keys, (0, 0.0, 0.0))  # count, sum, sum of squares (ms)
        self._steady_sums = dict.fromkeys(keys, (0, 0.0, 0.0))

    def add(self, times: dict[str, float]) -> None:
        """One sample's stage times (s; stages missing from ``times`` count 0)."""
        ms = {k: 1e3 * float(times.get(k, 0.0)) for k in STAGES}
        ms["compute"] = sum(ms[k] for k in COMPUTE_STAGES)
        ms["total"] = sum(ms[k] for k in STAGES)
        self.n += 1
        steady = self.n > self.warmup
        for sums in (self._all, self._steady_sums) if steady else (self._all,):
            for k, v in ms.items():
                c, s1, s2 = sums[k]
                sums[k] = (c + 1, s1 + v, s2 + v * v)
        self._last = (perf_counter(), process_time())
        if self.n == self.warmup:
            self._first = self._last

    def _span(self) -> tuple[int, float, float]:
        """(samples, wall s, CPU s) of the steady state (every sample when too few are left)."""
        if self.n > self.warmup >= 1 and self._first is not None:
            first = self._first
            return self.n - self.warmup, self._last[0] - first[0], self._last[1] - first[1]
        return self.n, self._last[0] - self.start, self._last[1] - self.cpu_start

    @property
    def cpu_ms(self) -> float:
        """Steady-state CPU time per sample (ms, every thread of the process)."""
        n, _, cpu = self._span()
        return 1e3 * cpu / n if n else math.nan

    def cpu_bound_hz(self, cores: int | None = None) -> tuple[float, float]:
        """The rate an idle machine would give at this CPU time per sample: on one core, and on
        ``cores`` (default: those this process may use) with perfect overlap."""
        cores = cores or len(os.sched_getaffinity(0))
        ms = self.cpu_ms
        return (1e3 / ms, cores * 1e3 / ms) if ms > 0 else (math.nan, math.nan)

    def __len__(self) -> int:
        return self.n

    @property
    def rate(self) -> float:
        """Steady-state samples per second (wall clock), NaN before any sample."""
        n, wall, _ = self._span()
        return n / wall if n and wall > 0 else math.nan

    def stage_ms(self) -> dict[str, tuple[float, float]]:
        """(mean, std) ms of every stage over the steady samples, and of ``compute`` (mapping +
        handcrafted + network) and ``total`` (every stage, as if nothing overlapped)."""
        sums = self._steady_sums if self.n > self.warmup >= 1 else self._all
        out = {}
        for k, (c, s1, s2) in sums.items():
            if not c:
                out[k] = (math.nan, math.nan)
                continue
            mean = s1 / c
            var = max(s2 - c * mean * mean, 0.0) / (c - 1) if c > 1 else 0.0
            out[k] = (mean, math.sqrt(var))
        return out

    def report(self) -> str:
        """The rate and the per-stage table, as the command prints it."""
        from tabulate import tabulate

        steady, wall, _ = self._span()
        ms = self.stage_ms()
        compute = ms["compute"][0]
        lines = [
            f"steady-state rate: {self.rate:.2f} Hz over {steady} samples ({wall:.2f} s wall, "
            f"reading and writing included; {len(self) - steady} warm-up samples left out)",
            f"mapping + costmap alone: {compute:.1f} ms per sample = {1e3 / compute:.1f} Hz",
            f"CPU time: {self.cpu_ms:.1f} ms per sample, all threads (an idle machine: "
            "{:.1f} Hz on one core, up to {:.1f} on all)".format(*self.cpu_bound_hz()),
        ]
        table = [[k, *ms[k]] for k in (*STAGES, "compute", "total")]
        lines.append(tabulate(table, headers=["stage", "mean ms", "std ms"], floatfmt=".2f",
                              tablefmt="github"))  # fmt: skip
        return "\n".join(lines)


class CostmapStream:
    """One model loaded once; ``stream(cloud, ...)`` makes one costmap per cloud (module
    docstring), ``stream.costmaps(cloud, alphas=...)`` one per alpha of a cloud mapped once.
    ``model`` is a ``.ckpt`` / ``.onnx`` path or a loaded ``Predictor``; ``mapping`` overrides
    its recorded mapping config, ``threads`` onnxruntime's threads, ``calibration`` (a file or
    a ``Calibration``) recalibrates alpha; ``cost`` is the handcrafted baseline's
    config (default: the model's robot, else ``CostConfig()``, Spot) unless ``baseline=False``
    -- a model that reads the handcrafted mu and sigma needs it. Its robot's sensor height
    follows each cloud's.
    Points at the sensor's origin (no-returns) and inside ``self_box`` (default none) are
    dropped, counted in each result's ``inputs``. ``fallback`` (a rule file or a
    ``FallbackRule``) makes each costmap's VaR / CVaR the blend with the handcrafted pair
    (``riskcvar.fallback``; the commands pass ``riskcvar.deploy.deployed_rule``'s)."""

    def __init__(
        self,
        model: str | Path | Predictor,
        alpha: float | str = 0.9,
        *,
        cost: CostConfig | None = None,
        baseline: bool = True,
        mapping: MappingConfig | None = None,
        threads: int | None = None,
        calibration: str | Path | Calibration | None = None,
        fallback: str | Path | FallbackRule | None = None,
        pose_sigma: float | None = None,
        warmup: int = WARMUP,
        self_box: SelfBox | None = None,
    ) -> None:
        keep_freed_memory()  # eager PyTorch would page-fault its maps in afresh on every pass
        single_threaded_blas()  # numpy's BLAS threads spin on a shared machine (runtime.py)
        if isinstance(model, Predictor):
            self.predictor = model
        else:
            self.predictor = load_predictor(model, mapping, threads)
        if calibration is not None:
            self.predictor.calibration = (
                calibration if isinstance(calibration, Calibration)
                else load_calibration(calibration)
            )  # fmt: skip
        self.fallback = load_rule(fallback) if isinstance(fallback, (str, Path)) else fallback
        self.alpha = parse_alpha(alpha)
        self.cost = (cost or self.predictor.cost or CostConfig()) if baseline else cost
        self.pose_sigma = pose_sigma
        self.self_box = self_box or SelfBox.none()
        self.timer = StageTimer(warmup)
        self._costs: dict[float, CostConfig] = {}

    @property
    def mapping(self) -> MappingConfig:
        return self.predictor.mapping

    def cost_for(self, sensor_height: float | None) -> CostConfig | None:
        """The baseline's config with its robot's sensor at ``sensor_height`` (None: as it is)."""
        if self.cost is None or sensor_height is None:
            return self.cost
        if sensor_height not in self._costs:  # one entry: a bag's height changes every window
            robot = replace(self.cost.robot, sensor_height=float(sensor_height))
            self._costs = {sensor_height: replace(self.cost, robot=robot)}
        return self._costs[sensor_height]

    def __call__(
        self,
        cloud: PointCloud,
        sensor_pose: SensorPose | np.ndarray | None = None,
        *,
        alpha: float | str | None = None,
        **options: Any,
    ) -> RiskCostmap:
        """The costmap of one cloud at ``alpha`` (default the stream's): ``costmaps`` with one
        alpha (the same options)."""
        alphas = [self.alpha if alpha is None else alpha]
        return self.costmaps(cloud, sensor_pose, alphas=alphas, **options)[0]

    def costmaps(
        self,
        cloud: PointCloud,
        sensor_pose: SensorPose | np.ndarray | None = None,
        *,
        alphas: Sequence[float | str] | None = None,
        time: float = math.nan,
        map_frame: np.ndarray | None = None,
        sensor_height: float | None = None,
        source: str = "cloud",
        timings: dict[str, float] | None = None,
        dropped: dict[str, int] | None = None,
    ) -> list[RiskCostmap]:
        """The costmaps of one cloud at each of ``alphas`` (default the stream's alpha), the
        cloud mapped once (``risk_maps.risk_costmaps``). ``cloud`` is in the sensor's frame
        with ``sensor_pose`` (a ``SensorPose`` or ``robot_T_sensor`` 4 x 4; its height sets the
        baseline's sensor height), or already in the robot frame when None (a bag's window:
        give ``sensor_height``). ``map_frame`` (world_T_map) and ``time`` go into the results.
        Stage times go to ``timer`` (and are added to ``timings``), one sample per call -- all
        the alphas of the cloud -- unless ``timings`` is given (the caller adds the sample
        itself). ``dropped``: points the caller's reading already dropped, per reason, added
        to this call's in each result's ``inputs``."""
        stages: dict[str, float] = {} if timings is None else timings
        t0 = perf_counter()
        counts = {"origin": 0}
        if sensor_pose is not None:
            T = sensor_pose.matrix() if isinstance(sensor_pose, SensorPose) else sensor_pose
            T = np.asarray(T, np.float64)
            if T.shape != (4, 4) or not np.isfinite(T).all():
                raise ValueError(f"{source}: sensor_pose must be a finite 4 x 4 robot_T_sensor")
            cloud, counts["origin"] = drop_origin(cloud)
            cloud = aggregate([cloud], [T], np.eye(4))
            sensor_height = float(T[2, 3]) if sensor_height is None else sensor_height
        cloud, counts["self_box"] = drop_self(cloud, self.self_box)
        cloud = check_cloud(cloud, source=source)
        lap = {"read": perf_counter() - t0}
        results = risk_costmaps(
            cloud,
            self.predictor,
            [self.alpha] if alphas is None else alphas,
            self.cost_for(sensor_height),
            pose_sigma=self.pose_sigma,
            map_frame=map_frame,
            time=time,
            source=source,
            timings=lap,
            fallback=self.fallback,
        )
        for reason, n in (dropped or {}).items():
            counts[reason] = counts.get(reason, 0) + n
        for result in results:
            result.inputs = drop_record(counts)
        for k, v in lap.items():  # added: the caller's reading is in there already
            stages[k] = stages.get(k, 0.0) + v
        if timings is None:
            self.timer.add(stages)
        return results


def stream_samples(
    stream: CostmapStream,
    samples: Iterable[Sample],
    *,
    alphas: Sequence[float | str] | None = None,
    out: Path | None = None,
    writer: CostmapBagWriter | None = None,
    png: bool = False,
    compress: bool = False,
    prefetch: int = 2,
    workers: int = 1,
    write_behind: int = 2,
    progress: bool = True,
    desc: str = "costmaps",
) -> StageTimer:
    """Every sample's costmap at each of ``alphas`` (default the stream's; the sample mapped
    once, ``CostmapStream.costmaps``), one npz per sample and alpha into ``out`` (``save``:
    with ``png`` a figure beside it, deflated with ``compress``), the messages into ``writer``.

    A pipeline: samples are read ``prefetch`` ahead in one thread; ``workers`` samples are
    mapped at once, each in a thread of its own (numpy, scipy and onnxruntime release the GIL,
    so on two cores two clouds in flight use both where one cloud cannot); the npz files are
    written up to ``write_behind`` behind in one more thread (figures are drawn here: pyplot
    is not thread-safe; the bag is written here too: its sqlite3 connection is this
    thread's). Results are written, and counted by the timer, in the samples' order, so an
    error -- of a sample's mapping or of a write -- comes after every costmap before it is
    written, and ends the stream. A progress bar; per-sample log lines are held back."""
    from tqdm import tqdm

    if workers < 1 or prefetch < 0 or write_behind < 0:
        raise ValueError(f"need workers >= 1, prefetch >= 0 and write_behind >= 0, got "
                         f"{workers}, {prefetch}, {write_behind}")  # fmt: skip
    alphas = list(alphas or [stream.alpha])
    names_of = functools.partial(npz_names, alphas=alphas)
    check_alphas(alphas)

    def compute(sample: Sample) -> tuple[list[RiskCostmap], dict[str, float]]:
        stages: dict[str, float] = {"read": sample.read_s}
        results = stream.costmaps(
            sample.cloud, alphas=alphas, time=sample.relative_time, map_frame=sample.map_frame,
            sensor_height=sample.sensor_height, source=sample.source, timings=stages,
            dropped=sample.counts,
        )  # fmt: skip
        return results, stages

    def write(sample: Sample, results: list[RiskCostmap], stages: dict[str, float]) -> None:
        t0 = perf_counter()
        if out is not None:
            for name, result in zip(names_of(sample.name), results, strict=True):
                npz = out / name
                save(result, npz, npz.with_suffix(".png") if png else None, compress=compress)
        stages["write"] = stages.get("write", 0.0) + perf_counter() - t0
        stream.timer.add(stages)

    behind = 0 if png else write_behind
    loggers = [logging.getLogger(n) for n in ("riskcvar.deploy", "riskcvar.io", "riskcvar.data")]
    levels = [q.level for q in loggers]
    for q in loggers:  # per-sample lines would flood the log: the bar counts the samples
        q.setLevel(max(q.level, logging.WARNING))
    bar = tqdm(desc=desc, unit="cloud", disable=not progress)
    mapped: deque[tuple[Sample, Future]] = deque()
    written: deque[Future] = deque()

    def finish_oldest(write_pool: ThreadPoolExecutor) -> None:
        sample, future = mapped.popleft()
        results, stages = future.result()  # in order: raises the first failed mapping's error
        if writer is not None:
            t0 = perf_counter()
            writer.write(results, sample.stamp)
            stages["write"] = perf_counter() - t0
        if behind <= 0:
            write(sample, results, stages)
        else:
            written.append(write_pool.submit(write, sample, results, stages))
            while len(written) > behind:  # bounded: the oldest write must be done
                written.popleft().result()
        bar.update()

    try:
        with (
            ThreadPoolExecutor(workers, thread_name_prefix="riskcvar-map") as map_pool,
            ThreadPoolExecutor(1, thread_name_prefix="riskcvar-write") as write_pool,
        ):
            inputs, failed = prefetched(iter(samples), prefetch), None
            while failed is None:
                try:
                    sample = next(inputs)
                except StopIteration:
                    break
                except Exception as err:  # a bad input: after the costmaps before it
                    failed = err
                    break
                mapped.append((sample, map_pool.submit(compute, sample)))
                while len(mapped) >= workers + 1 or (workers == 1 and mapped):
                    finish_oldest(write_pool)
            while mapped:
                finish_oldest(write_pool)
            while written:  # in order; raises the first failed write's error
                written.popleft().result()
            if failed is not None:
                raise failed
    finally:
        for _, future in mapped:
            future.cancel()
        bar.close()
        for q, level in zip(loggers, levels, strict=True):
            q.setLevel(level)
    return stream.timer
