"""What a planning check needs to know, in one place: the planner's cell costs, the goals, the
scoring, and the risk levels planned at. ``riskcvar-plan`` takes its options'
defaults from here."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PlanConfig:
    """Planning on a costmap and judging the plan by the truth.

    Cells: a move through a cell of cost c costs ``eps + c`` per metre (``eps`` weighs length
    against cost); cells with ``c >= lethal`` are forbidden; unknown cells are forbidden
    (``unknown=None``) or cost ``unknown``. ``footprint_radius`` (m) dilates every costmap by a
    disk before planning, and the truth's lethal cells as well before scoring: a robot of that
    radius. The default 0 is right for riskcvar's costs, whose collision component already
    makes every cell within the inscribed radius of an obstacle lethal (``riskcvar.cost``).
    Unknown cells within ``start_clearance`` (m) of the robot count as free ground: it stands
    there (a LiDAR's blind spot around the robot would otherwise wall it in); 0.6 m is a
    Spot's circumscribed radius.

    Goals: up to ``ahead_goals`` positions of the recorded traverse ahead of the robot, at least
    ``min_goal_distance`` (m) away, on cells the robot has seen and the truth does not forbid;
    and, beside each of them, goals shifted by ``lateral_offsets`` (m, perpendicular to the
    traverse, snapped to the nearest such cell within ``snap_radius``).

    Scores: ``risk_alpha`` is the level of the realised risk, the CVaR over the K label draws
    of a path's max and summed cost. ``alphas`` (constant alpha images) and ``radial`` (the
    paper's radial pattern) are the risk levels each method plans at.
    """

    lethal: float = 0.99
    eps: float = 0.1
    unknown: float | None = None
    footprint_radius: float = 0.0
    start_clearance: float = 0.6
    ahead_goals: int = 3
    min_goal_distance: float = 2.0
    lateral_offsets: tuple[float, ...] = (-2.0, 2.0)
    snap_radius: float = 1.0
    risk_alpha: float = 0.9
    alphas: tuple[float, ...] = (0.1, 0.5, 0.9)
    radial: bool = True

    def __post_init__(self) -> None:
        if not 0.0 < self.lethal <= 1.0:
            raise ValueError(f"lethal must lie in (0, 1], got {self.lethal}")
        if self.eps <= 0:
            raise ValueError(f"eps must be > 0 (a path's length must cost), got {self.eps}")
        if self.unknown is not None and not 0.0 <= self.unknown < self.lethal:
            raise ValueError(f"unknown must be None (forbidden) or in [0, lethal), got "
                             f"{self.unknown}")  # fmt: skip
        lengths = (self.footprint_radius, self.start_clearance, self.snap_radius,
                   self.min_goal_distance)  # fmt: skip
        if min(lengths) < 0:
            raise ValueError("footprint_radius, start_clearance, snap_radius and "
                             "min_goal_distance must be >= 0")  # fmt: skip
        if self.ahead_goals < 1:
            raise ValueError(f"ahead_goals must be >= 1, got {self.ahead_goals}")
        if not 0.0 <= self.risk_alpha < 1.0:
            raise ValueError(f"risk_alpha must lie in [0, 1), got {self.risk_alpha}")
        if any(not 0.0 <= a <= 1.0 for a in self.alphas):
            raise ValueError(f"alphas must lie in [0, 1], got {self.alphas}")
