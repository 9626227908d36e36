import numpy as np
import pytest
from scipy import ndimage

from riskcvar.frames import pose_matrix
from riskcvar.sim.environments import ENVIRONMENTS, make_world
from riskcvar.sim.odometry import OdometryConfig, registration_errors
from riskcvar.sim.recording import SimConfig, realisation, record, sensor_groups, to_map_frame
from riskcvar.sim.sensors import LidarConfig, Scene, cast_group, lidar_rays, realise
from riskcvar.sim.terrain import Raster, stamp_boxes, stamp_cones
from riskcvar.sim.trajectory import Trajectory, TrajectoryConfig
from riskcvar.sim.world import MATERIAL, REFLECTIVITY, World


def room(water: bool = False, material: str = "concrete") -> World:
    """A flat 20 x 20 m room, floor at 0, ceiling at 3 m, 1 m thick walls."""
    r = Raster((200, 200), 0.1)
    x, y = r.centres()
    inside = (x > 1) & (x < 19) & (y > 1) & (y < 19)
    ground = np.where(inside, 0.0, 4.0)
    wet = np.full(r.shape, np.nan, np.float32)
    if water:
        wet[inside] = 0.2
        ground = np.where(inside, -0.5, ground)
    mat = np.full(r.shape, MATERIAL[material], np.uint8)
    nodes = np.array([[5.0, 10.0], [15.0, 10.0]])
    return World("test", 0, r, ground, np.full(r.shape, 3.0), mat, mat.copy(), wet, nodes,
                 np.array([[0, 1]]))  # fmt: skip


def test_stamps_have_known_heights():
    r = Raster((50, 50), 0.1)
    f = np.zeros(r.shape)
    stamp_boxes(f, r, np.array([[2.5, 2.5]]), np.array([[1.0, 0.6]]), np.zeros(1), np.ones(1))
    assert f.max() == 1.0 and (f > 0).sum() == 10 * 6
    g = np.zeros(r.shape)
    stamp_cones(g, r, np.array([[2.55, 2.55]]), np.array([0.5]), 1.0)
    assert g.max() == pytest.approx(0.5, abs=0.08) and (g > 0).sum() * 0.01 < np.pi * 0.25
    assert r.sample(f, np.array([[2.5, 2.5], [9.0, 9.0]]), cval=-1.0).tolist() == [1.0, -1.0]


@pytest.mark.parametrize("env", list(ENVIRONMENTS))
def test_worlds_are_seeded_closed_and_walkable(env):
    w = make_world(env, 3)
    again = make_world(env, 3)
    assert np.array_equal(w.ground, again.ground) and np.array_equal(w.nodes, again.nodes)
    other = make_world(env, 4).ground
    assert other.shape != w.ground.shape or not np.allclose(other, w.ground)
    # the passage graph and the smoothed traverse stay in the open with room for the robot
    assert (w.headroom(w.nodes) > 0.95).all(), env
    traverse = Trajectory(w, 150.0, TrajectoryConfig(), seed=3)
    assert w.headroom(traverse.xy).min() > 0.95, env
    # rays in all directions from the sensor at every node hit something: no leaks
    scene = Scene(w, nthreads=1)
    d = np.random.default_rng(0).standard_normal((2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.concatenate([w.nodes, w.elevation(w.nodes)[:, None] + 0.6], 1)
    o = np.repeat(o, len(d) // len(o) + 1, axis=0)[: len(d)]
    hit = scene.cast(o.astype(np.float32), d.astype(np.float32))
    escaped = ~np.isfinite(hit["t"])
    assert escaped.mean() < 1e-3, f"{env}: {escaped.sum()} rays left the world"


def test_vlp16_on_a_flat_floor():
    w = room()
    scene = Scene(w, nthreads=1)
    g = lidar_rays(LidarConfig())
    assert g.directions.shape == (16 * 1800, 3)
    pose = pose_matrix(10.0, 10.0, 0.0, 0.0, 0.0, 0.3)[None]
    hits = cast_group(scene, g, pose)
    low = np.arange(16 * 1800) < 1800  # the -15 deg beam
    assert np.allclose(hits.range[0, low], 0.6 / np.sin(np.deg2rad(15)), atol=1e-3)
    assert np.allclose(hits.cos_incidence[0, low], np.sin(np.deg2rad(15)), atol=1e-3)
    ret = realise(hits, g, np.random.default_rng(0))
    z = ret.points[ret.rays < 1800, 2]
    assert abs(z.mean()) < 0.003 and 0.002 < z.std() < 0.01  # 1.5 cm range noise at 15 deg
    assert 0.02 < 1 - len(ret.rays) / (16 * 1800) < 0.2  # dropouts
    assert ret.splits.tolist() == [0, len(ret.rays)]


def test_water_returns_nothing_and_dark_is_dim():
    g = lidar_rays(LidarConfig())
    pose = pose_matrix(10.0, 10.0, 0.0, 0.0, 0.0, 0.0)[None]
    wet = cast_group(Scene(room(water=True), 1), g, pose)
    assert not np.isfinite(wet.range[0, :1800]).any()  # the low beam sees only water
    hits = {m: cast_group(Scene(room(material=m), 1), g, pose) for m in ("paint", "basalt")}
    inten = {m: realise(h, g, np.random.default_rng(1)).intensity.mean() for m, h in hits.items()}
    assert inten["paint"] > 3 * inten["basalt"]
    assert hits["basalt"].reflectivity.max() == pytest.approx(REFLECTIVITY[MATERIAL["basalt"]])


def test_odometry_error_grows_backwards_and_vanishes_at_scale_zero():
    d = np.linspace(0, 4, 9)
    c = np.zeros((9, 3))
    cfg = OdometryConfig(attitude_deg=0.0, slip_probability=0.0)
    errs = np.stack([registration_errors(d, d, c, cfg, np.random.default_rng(i))
                     for i in range(300)])  # fmt: skip
    spread = errs[:, :, 0, 3].std(axis=0)
    assert spread[-1] > 2 * spread[0] and spread[-1] == pytest.approx(
        np.hypot(cfg.drift_xy * 2, cfg.jitter_xy), rel=0.2
    )
    zero = registration_errors(d, d, c, OdometryConfig(scale=0.0), np.random.default_rng(0))
    assert np.allclose(zero, np.eye(4))


def test_traverse_speed_and_realisations():
    w = make_world("SO", 0)
    cfg = SimConfig()
    tr = Trajectory(w, 60.0, cfg.trajectory, seed=0)
    v = np.linalg.norm(np.diff(tr.xy, axis=0), axis=1) / np.diff(tr.t)
    assert v.max() <= TrajectoryConfig().speed_max + 1e-9
    scene = Scene(w, 1)
    rec = record(scene, tr, 20.0, cfg, sensor_groups(cfg))
    assert [len(g.times) for g in rec.groups] == [11, 5]  # 2 s at 5 Hz and at 2 Hz
    a = to_map_frame(realisation(rec, tr, cfg, np.random.default_rng(0)))[0]
    b = to_map_frame(realisation(rec, tr, cfg, np.random.default_rng(0)))[0]
    c = to_map_frame(realisation(rec, tr, cfg, np.random.default_rng(1)))[0]
    assert np.array_equal(a, b) and len(a) != len(c)
    # with perfect odometry, points on flat floor lie on the world's surface (range noise aside)
    cfg.odometry.scale = 0.0
    a = to_map_frame(realisation(rec, tr, cfg, np.random.default_rng(0)))[0]
    world = a @ rec.map_frame[:3, :3].T + rec.map_frame[:3, 3]
    flat = (ndimage.maximum_filter(w.ground, 5) - ndimage.minimum_filter(w.ground, 5)) < 0.02
    on = w.raster.sample(flat.astype(float), world[:, :2], 0.0, order=0) > 0.5
    err = world[on, 2] - w.elevation(world[on, :2])
    assert on.sum() > 5000 and np.median(np.abs(err)) < 0.005
