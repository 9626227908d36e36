"""One training sample: the network inputs from one noise realisation of the robot's record, K
label draws from K independent realisations, and the truth.

R, the cost the robot will meet, is a random variable given its observation (the paper's
p(R | m)). We realise it honestly: every draw repeats what is uncertain about the map and the
robot -- another draw of odometry drift and registration error, of range noise and dropouts,
and of the robot-ground interaction (the step it clears, the slope it climbs, the drop it
steps down, the roughness it tolerates) -- through the same mapping and handcrafted cost. The
physical rays are cast once from the true poses (``riskcvar.sim.recording``): only what
differs between realisations is redrawn, which keeps K = 8 cheap.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from riskcvar.cost import CostConfig, CostMap, costmap
from riskcvar.io.pointcloud import PointCloud, aggregate
from riskcvar.mapping import ElevationMap, MappingConfig, build_map
from riskcvar.mapping.pipeline import MapProducts
from riskcvar.sim.recording import Realisation, Record, SimConfig, realisation, record
from riskcvar.sim.sensors import RayGroup, Scene
from riskcvar.sim.trajectory import Trajectory
from riskcvar.sim.truth import truth_maps
from riskcvar.sim.world import World

#: The robot-interaction parameters a label draw redraws, and where they live.
ROBOT_PARAMETERS = ("max_step", "max_drop", "max_slope_deg")
COST_PARAMETERS = ("roughness_lethal",)


@dataclass
class InteractionConfig:
    """Uniform ranges ``[low, high]`` of the robot-ground interaction per label draw (the
    nominal Spot clears 0.3 m steps and drops and walks 30 deg slopes; how far it really gets
    depends on footing, gait and luck). The truth and the input use the nominal values."""

    max_step: list[float] = field(default_factory=lambda: [0.2, 0.4])
    max_drop: list[float] = field(default_factory=lambda: [0.2, 0.4])
    max_slope_deg: list[float] = field(default_factory=lambda: [24.0, 36.0])
    roughness_lethal: list[float] = field(default_factory=lambda: [0.07, 0.14])

    def draw(self, rng: np.random.Generator) -> dict[str, float]:
        out = {}
        for f in dataclasses.fields(self):
            lo, hi = getattr(self, f.name)
            if not lo <= hi:
                raise ValueError(f"interaction.{f.name}: need low <= high, got {[lo, hi]}")
            out[f.name] = float(rng.uniform(lo, hi))
        return out


def interacting(cost: CostConfig, params: dict[str, float]) -> CostConfig:
    """``cost`` with the robot-interaction parameters of one draw."""
    robot = dataclasses.replace(cost.robot, **{k: params[k] for k in ROBOT_PARAMETERS})
    return dataclasses.replace(cost, robot=robot, **{k: params[k] for k in COST_PARAMETERS})


@dataclass
class LabelConfig:
    """How labels are drawn: the robot-interaction ranges and the truth's sub-samples per cell
    side (the pose uncertainty the mapping is told is ``MappingConfig.pose_sigma``)."""

    interaction: InteractionConfig = field(default_factory=InteractionConfig)
    truth_subsamples: int = 3

    def __post_init__(self) -> None:
        if self.truth_subsamples < 1:
            raise ValueError(f"need truth_subsamples >= 1: {self}")


def cloud_of(real: Realisation) -> PointCloud:
    """A realisation's scans aggregated in its believed robot frame (``riskcvar.io.pointcloud``)."""
    scans = [PointCloud(s.xyz, s.intensity, None, s.ranges) for s in real.scans]
    return aggregate(
        scans, [s.pose for s in real.scans], real.body_pose, [s.time for s in real.scans],
        now=real.now,
    )  # fmt: skip


@dataclass
class Timer:
    """Seconds spent per stage (for the benchmark)."""

    seconds: dict[str, float] = field(default_factory=dict)

    def add(self, stage: str, since: float) -> float:
        now = time.perf_counter()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + now - since
        return now


def label_draw(
    cloud: PointCloud,
    mapping: MappingConfig,
    cost: CostConfig,
    cfg: LabelConfig,
    rng: np.random.Generator,
    timer: Timer | None = None,
) -> tuple[np.ndarray, list[float]]:
    """One label draw from a realisation's ``cloud``: the robot-interaction parameters drawn
    from ``rng``, the cloud mapped (no network inputs), its handcrafted mean cost under them.
    Returns the cost map and the parameters in ``ROBOT_PARAMETERS + COST_PARAMETERS`` order;
    simulated samples and imported bags share it."""
    timer = timer or Timer()
    t = time.perf_counter()
    p = cfg.interaction.draw(rng)
    t = timer.add("realisations", t)
    prod = build_map(cloud, mapping, features=False, voxels=False)
    t = timer.add("mapping", t)
    mu = costmap(prod.elevation, prod.obstacles, interacting(cost, p), with_sigma=False).mu
    timer.add("cost", t)
    return mu, [p[n] for n in ROBOT_PARAMETERS + COST_PARAMETERS]


def sample_arrays(
    products: MapProducts,
    base: CostMap,
    labels: np.ndarray,
    interaction: np.ndarray,
    *,
    truth: np.ndarray,
    truth_elevation: np.ndarray,
    pose: np.ndarray,
    believed_pose: np.ndarray,
    map_frame: np.ndarray,
) -> dict[str, np.ndarray]:
    """The arrays of one sample (``riskcvar.data.writer.SAMPLE_ARRAYS``) from the input
    realisation's map products and handcrafted cost, the K label draws and their interaction
    parameters, the truth and the poses: simulated samples and imported bags share it."""
    return {
        "features": products.features,
        "voxels": products.voxels,
        "known": products.elevation.known,
        "labels": labels,
        "truth": truth,
        "truth_elevation": truth_elevation,
        "mu": base.mu,
        "sigma": base.sigma,
        "components": base.component_stack(),
        "interaction": interaction,
        "pose": pose,
        "believed_pose": believed_pose,
        "map_frame": map_frame,
    }


def make_sample(
    world: World,
    scene: Scene,
    trajectory: Trajectory,
    groups: list[RayGroup],
    now: float,
    sim: SimConfig,
    mapping: MappingConfig,
    cost: CostConfig,
    cfg: LabelConfig,
    label_draws: int,
    rng: np.random.Generator,
    timer: Timer | None = None,
    keep_cloud: bool = False,
) -> dict[str, np.ndarray]:
    """The arrays of the sample at time ``now`` of a traverse (float32/float64; the store
    decides what goes to disk as float16). See ``riskcvar.data.writer.SAMPLE_ARRAYS``."""
    timer = timer or Timer()
    t = time.perf_counter()
    rec: Record = record(scene, trajectory, now, sim, groups)
    t = timer.add("raycast", t)
    streams = rng.spawn(label_draws + 1)
    real = realisation(rec, trajectory, sim, streams[0])
    cloud = cloud_of(real)
    t = timer.add("realisations", t)
    products = build_map(cloud, mapping)
    t = timer.add("mapping", t)
    base = costmap(products.elevation, products.obstacles, cost)
    t = timer.add("cost", t)
    labels = np.full((label_draws, *mapping.grid.shape), np.nan, np.float32)
    params = np.zeros((label_draws, len(ROBOT_PARAMETERS + COST_PARAMETERS)), np.float32)
    for k in range(label_draws):
        draw_rng = streams[k + 1]
        cloud_k = cloud_of(realisation(rec, trajectory, sim, draw_rng, intensity=False))
        t = timer.add("realisations", t)
        labels[k], params[k] = label_draw(cloud_k, mapping, cost, cfg, draw_rng, timer)
        t = time.perf_counter()
    r = cost.robot
    elevation, blocked = truth_maps(world, rec.map_frame, mapping.grid, r.body_clearance,
                                    r.height, mapping.segmentation.ground_band,
                                    cfg.truth_subsamples)  # fmt: skip
    truth = costmap(ElevationMap.from_heightmap(mapping.grid, elevation), blocked, cost,
                    with_sigma=False)  # fmt: skip
    timer.add("cost", t)
    out = sample_arrays(
        products, base, labels, params, truth=truth.mu, truth_elevation=elevation,
        pose=rec.body_pose, believed_pose=real.body_pose, map_frame=rec.map_frame,
    )  # fmt: skip
    if keep_cloud:
        out["cloud"] = products.cloud.xyz
        out["cloud_labels"] = products.labels
    return out
