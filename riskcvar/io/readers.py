"""Point cloud files in, a ``PointCloud`` in the file's own (sensor) frame out: KITTI ``.bin``,
PCD and PLY (``riskcvar.io.pcd`` / ``riskcvar.io.ply``: the header checked whole before numpy
parses the payload), ``.npz`` / ``.npy`` (headers checked against their sizes). Every failure
is an ``InputError`` naming the file -- a missing one, an unreadable one, one that is not what
its suffix says -- and a file whose coordinates are mostly not metres (float bytes declared as
integers, the wrong endianness) is refused here, before anything maps it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from riskcvar.errors import InputError
from riskcvar.io.pointcloud import PointCloud, rows_max

#: Where a point array lies inside a ``.npz`` file: (N, 3) xyz or (N, 4) xyz + intensity.
NPZ_KEY = "points"
#: Optional per-point arrays a ``.npz`` may hold next to ``points``.
NPZ_OPTIONAL = ("intensity", "age", "ranges")
#: Attribute names (lower case) that PCD / PLY writers use for LiDAR intensity.
INTENSITY_NAMES = ("intensity", "intensities", "reflectance", "remission", "scalar_intensity")
SUFFIXES = (".bin", ".pcd", ".ply", ".npz", ".npy")
#: KITTI's Velodyne HDL-64E: 1.73 m above the road, about 0.4 deg between its beams.
KITTI_SENSOR_HEIGHT = 1.73
KITTI_BEAM_SPACING_DEG = 0.4
#: A ``.bin``'s 4th column is reflectance (>= 0). Where more than this share of it is negative,
#: the file is N x 3 float32 read as N x 4 (the 4th "column" then holds coordinates): refused,
#: unless ``bin_columns=3`` says it is N x 3. Fewer negative values are bad reflectances of real
#: points: ``riskcvar.io.bounds.check_cloud`` drops those points, counted.
BIN_N3_SHARE = 0.01
#: No LiDAR measures beyond a kilometre (``riskcvar.io.bounds.PhysicalBounds``): a file whose
#: finite points mostly lie beyond is not in metres -- float bytes declared as integers, the
#: wrong endianness or unit -- and is refused when read.
PLAUSIBLE_COORDINATE = 1000.0


def read_points(path: str | Path, *, key: str = NPZ_KEY, bin_columns: int = 4) -> PointCloud:
    """Read a point cloud file, in its own (sensor) frame.

    * ``.bin``: KITTI Velodyne, N x 4 little-endian float32 (x, y, z, reflectance);
      ``bin_columns=3`` for N x 3 files (x, y, z; the ambiguity is decided here:
      ``BIN_N3_SHARE``).
    * ``.pcd`` / ``.ply``: ``riskcvar.io.pcd`` / ``riskcvar.io.ply``, which check the header
      against the data before numpy parses it; an ``intensity`` field survives (also read
      under the names in ``INTENSITY_NAMES``).
    * ``.npz``: array ``key`` (default ``points``) of shape (N, 3) or (N, 4) (4th column:
      intensity), optionally ``intensity``, ``age`` and ``ranges`` arrays of N values.
    * ``.npy``: one (N, 3) or (N, 4) array.

    A missing file raises ``FileNotFoundError``; an unreadable, truncated, malformed or
    unsupported file, or one whose coordinates are mostly not metres
    (``PLAUSIBLE_COORDINATE``), an ``InputError`` naming the file. NaN / inf points are kept:
    ``sanitize`` drops them, counted.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path} is a directory, not a point cloud file (nor a ROS 2 bag: it "
                         "holds no metadata.yaml)", path)  # fmt: skip
    if not path.is_file():
        raise FileNotFoundError(f"no point cloud file at {path}")
    if bin_columns not in (3, 4):
        raise ValueError(f"bin_columns must be 3 or 4, got {bin_columns}")
    try:
        cloud = _read(path, key, bin_columns)
    except InputError:
        raise
    except ValueError as err:  # the readers' messages name the file
        text = str(err) if str(path) in str(err) else f"{path}: {err}"
        raise InputError(text, path) from None
    except OSError as err:  # permissions, a device error, ...
        raise InputError(f"{path}: cannot read it ({err.strerror or err})", path) from None
    _refuse_implausible(path, cloud)
    return cloud


def _read(path: Path, key: str, bin_columns: int) -> PointCloud:
    suffix = path.suffix.lower()
    if suffix == ".bin":
        return _read_kitti(path, bin_columns)
    if suffix in (".pcd", ".ply"):
        return _read_columns(path)
    if suffix in (".npz", ".npy"):
        return _read_numpy(path, key)
    raise InputError(
        f"{path}: unsupported point cloud format '{suffix}' (use one of {SUFFIXES})", path
    )


def _refuse_implausible(path: Path, cloud: PointCloud) -> None:
    """The file's finite points mostly beyond ``PLAUSIBLE_COORDINATE``: an ``InputError``."""
    with np.errstate(invalid="ignore"):
        mag = rows_max(np.abs(cloud.xyz))
    finite = np.isfinite(mag)
    n = int(np.count_nonzero(finite))
    far = int(np.count_nonzero(mag[finite] > PLAUSIBLE_COORDINATE))
    if n and far > 0.5 * n:
        raise InputError(
            f"{path}: {far:,} of its {n:,} finite points lie beyond {PLAUSIBLE_COORDINATE:g} m "
            f"(up to {float(mag[finite].max()):.3g}): not coordinates in metres (float bytes "
            "declared as integers, another byte order or unit?)",
            path,
        )


def _read_kitti(path: Path, columns: int = 4) -> PointCloud:
    size = path.stat().st_size
    width = 4 * columns
    if size % width:
        raise InputError(
            f"{path}: {size} bytes is not a whole number of KITTI points (N x {columns} "
            f"float32 = {width} bytes each): truncated or not a KITTI .bin file"
            + ("" if columns == 3 else " (an N x 3 file: --bin-columns 3)"),
            path,
        )
    data = np.fromfile(path, dtype="<f4").reshape(-1, columns)
    _check_float32(path, data)
    if columns == 3:
        return PointCloud(data)
    negative = int(np.count_nonzero(data[:, 3] < 0))
    if negative > BIN_N3_SHARE * len(data):  # reflectance is >= 0: N x 3 read as N x 4?
        raise InputError(
            f"{path}: {negative:,} of {len(data):,} points have negative reflectance when read "
            "as KITTI x, y, z, reflectance: an N x 3 float32 file? (--bin-columns 3 reads it so)",
            path,
        )
    return PointCloud(data[:, :3], intensity=data[:, 3])


#: No LiDAR coordinate lies beyond 100 km or, unless exactly 0, within a micrometre of 0: values
#: outside mean the bytes are not float32 (float32 data saved as float64 reads as ~1e-19, 2, 4e19).
_ABSURD_RANGE = (1e-6, 1e5)


def _check_float32(path: Path, data: np.ndarray) -> None:
    """Refuse a .bin whose bytes are not float32 points (float64, integers): read as float32
    their coordinates are mostly absurd (``_ABSURD_RANGE``, NaN). A few NaN points of a real
    scan are fine (``sanitize`` drops them, counted)."""
    xyz = data[:, :3]
    if not len(xyz):
        return
    with np.errstate(invalid="ignore", over="ignore"):
        mag = np.abs(xyz)
        lo, hi = _ABSURD_RANGE
        absurd = ~(mag <= hi) | ((mag > 0) & (mag < lo))  # NaN and inf are not <= hi
    share = float(np.count_nonzero(absurd[:, 0] | absurd[:, 1] | absurd[:, 2])) / len(xyz)
    if share > 0.5:
        raise ValueError(
            f"{path}: {share:.0%} of the points have absurd coordinates when read as KITTI "
            "float32 x, y, z, reflectance: wrong dtype (float64 or integer data?)"
        )


def _from_array(path: Path, points: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    if points.ndim != 2 or points.shape[1] not in (3, 4):
        raise ValueError(f"{path}: points must be (N, 3) or (N, 4), got shape {points.shape}")
    if not np.issubdtype(points.dtype, np.number):
        raise ValueError(f"{path}: points must be numeric, got dtype {points.dtype}")
    return points[:, :3], (points[:, 3] if points.shape[1] == 4 else None)


def _read_numpy(path: Path, key: str) -> PointCloud:
    from riskcvar.io.numpy_files import read_npy, read_npz  # headers checked against sizes

    if path.suffix.lower() == ".npy":
        xyz, intensity = _from_array(path, read_npy(path))
        return PointCloud(xyz, intensity)
    extra = read_npz(path, key, NPZ_OPTIONAL)
    xyz, intensity = _from_array(path, extra.pop(key))
    if intensity is not None and "intensity" in extra:
        raise ValueError(f"{path}: intensity given twice ((N, 4) '{key}' and 'intensity')")
    if intensity is not None:
        extra["intensity"] = intensity
    try:
        return PointCloud(xyz, **extra)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from err


def _read_columns(path: Path) -> PointCloud:
    """A PCD or PLY file through the validating readers of ``riskcvar.io`` (never open3d,
    whose readers trust the header: a bad COUNT can crash the process)."""
    from riskcvar.io.pcd import read_pcd
    from riskcvar.io.ply import read_ply

    columns = read_pcd(path) if path.suffix.lower() == ".pcd" else read_ply(path)
    xyz = np.column_stack([columns["x"], columns["y"], columns["z"]])
    intensity = next((columns[a] for a in INTENSITY_NAMES if a in columns), None)
    with np.errstate(over="ignore"):  # doubles beyond float32 become inf: dropped, counted
        return PointCloud(xyz, intensity)
