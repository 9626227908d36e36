"""What enters the map is physically plausible: the one check of a point cloud, for library
callers (``riskcvar.mapping.build_map`` runs it) as for the commands.

``check_cloud`` drops the points with a coordinate, range or age outside ``PhysicalBounds`` or
a negative or infinite intensity, counted per reason, and refuses a cloud that is mostly such
points (its bytes were not what the reader thought: integers read as floats, another unit, a
corrupt file). A NaN intensity is "not measured": the point stays, its xyz are good. A cloud
comes out marked ``checked``, so a later stage does not check it again.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from riskcvar.errors import InputError
from riskcvar.io.pointcloud import PointCloud, rows_all

log = logging.getLogger("riskcvar.io")


@dataclass(frozen=True)
class PhysicalBounds:
    """What a LiDAR point in the robot frame can be: ``max_coordinate`` (m, each of x, y, z),
    ``max_range`` (m from its sensor), ``max_age`` (s; ages are never negative), and the
    share of points outside them above which the whole cloud is refused."""

    max_coordinate: float = 1000.0
    max_range: float = 1000.0
    max_age: float = 3600.0
    max_dropped_share: float = 0.5

    def __post_init__(self) -> None:
        values = (self.max_coordinate, self.max_range, self.max_age)
        if not all(np.isfinite(v) and v > 0 for v in values):
            raise ValueError(f"physical bounds must be finite and > 0, got {values}")
        if not 0.0 <= self.max_dropped_share <= 1.0:
            raise ValueError(f"max_dropped_share must lie in [0, 1], got {self.max_dropped_share}")


def out_of_bounds(cloud: PointCloud, bounds: PhysicalBounds) -> dict[str, np.ndarray]:
    """Per reason, which points break ``bounds`` (boolean masks; a NaN coordinate, range or
    age breaks them, a NaN intensity does not)."""
    with np.errstate(invalid="ignore"):
        # one pass: |x|, |y|, |z| <= max is False for NaN too
        reasons = {"coordinate": ~rows_all(np.abs(cloud.xyz) <= bounds.max_coordinate)}
        if cloud.ranges is not None:
            reasons["range"] = ~((cloud.ranges >= 0) & (cloud.ranges <= bounds.max_range))
        if cloud.age is not None:
            reasons["age"] = ~((cloud.age >= 0) & (cloud.age <= bounds.max_age))
        if cloud.intensity is not None:
            reasons["intensity"] = (cloud.intensity < 0) | np.isinf(cloud.intensity)
    return reasons


def check_cloud(
    cloud: PointCloud,
    bounds: PhysicalBounds | None = None,
    *,
    source: str = "point cloud",
    counts: dict[str, int] | None = None,
) -> PointCloud:
    """``cloud`` without the points outside ``bounds`` (module docstring), each reason
    counted in the log and, when given, in ``counts`` (``out_of_bounds``: how many went); an
    ``InputError`` naming ``source`` when more than ``max_dropped_share`` of them go."""
    if cloud.checked and bounds is None:
        return cloud
    bounds = bounds or PhysicalBounds()
    reasons = out_of_bounds(cloud, bounds)
    bad = np.zeros(len(cloud), bool)
    for mask in reasons.values():
        bad |= mask
    n_bad = int(bad.sum())
    if counts is not None:
        counts["out_of_bounds"] = counts.get("out_of_bounds", 0) + n_bad
    if not n_bad:
        return replace(cloud, checked=True)
    found = ", ".join(f"{int(m.sum()):,} {name}" for name, m in reasons.items() if m.any())
    if n_bad > bounds.max_dropped_share * len(cloud):
        raise InputError(
            f"{source}: {n_bad:,} of {len(cloud):,} points are outside the physical bounds "
            f"({found}; |x|, |y|, |z| <= {bounds.max_coordinate:g} m, ranges <= "
            f"{bounds.max_range:g} m, ages in [0, {bounds.max_age:g}] s, intensities >= 0): "
            "not a point cloud in metres, or a corrupt file"
        )
    log.warning("%s: dropped %s of %s points outside the physical bounds (%s)", source,
                f"{n_bad:,}", f"{len(cloud):,}", found)  # fmt: skip
    return replace(cloud.select(~bad), checked=True)
