"""One deployed costmap and what its npz holds."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from riskcvar.grid import GridSpec


@dataclass
class RiskCostmap:
    """One costmap: the learned VaR / CVaR at ``alpha`` (NaN where unknown), the known mask,
    the handcrafted baseline (None with ``baseline=False``), the elevation, and where it is:
    ``map_frame`` (world_T_map of the grid's frame; the identity for a single file), ``time``
    (relative bag time of the newest scan, NaN for a file); ``inputs`` what the input checks
    found (``riskcvar.commands.costmap.run``: points dropped per reason, the sensor's level as
    given and from the ground, how the pose was set), saved with the arrays; the
    unfamiliar-terrain score (``riskcvar.unfamiliar``: NaN when the model carries no training
    feature density) with the threshold above which the scan counts as unfamiliar. With a
    fallback rule (``riskcvar.fallback``, ``riskcvar.deploy.deployed_rule``) ``var`` / ``cvar``
    are the blend of the learned and handcrafted pairs, ``model_var`` / ``model_cvar`` the
    network's own pair and ``fallback_weight`` the per-cell handcrafted weight."""

    grid: GridSpec
    alpha_spec: str
    alpha: np.ndarray
    var: np.ndarray
    cvar: np.ndarray
    known: np.ndarray
    elevation: np.ndarray
    mu: np.ndarray | None
    sigma: np.ndarray | None
    handcrafted_var: np.ndarray | None
    handcrafted_cvar: np.ndarray | None
    map_frame: np.ndarray
    time: float
    source: str
    model: str
    unfamiliar_score: float = float("nan")
    unfamiliar_threshold: float = float("nan")
    model_var: np.ndarray | None = None
    model_cvar: np.ndarray | None = None
    fallback_weight: np.ndarray | None = None
    inputs: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def unfamiliar(self) -> bool:
        """The score is above the model's threshold (False when either is NaN)."""
        return bool(self.unfamiliar_score > self.unfamiliar_threshold)

    def arrays(self) -> dict[str, np.ndarray]:
        """What the npz holds (numeric arrays and two strings; ``np.load`` needs no pickle)."""
        out = {
            "var": self.var,
            "cvar": self.cvar,
            "known": self.known,
            "alpha": self.alpha,
            "alpha_spec": np.asarray(self.alpha_spec),
            "elevation": self.elevation,
            "resolution": np.float64(self.grid.resolution),
            "size": np.int64(self.grid.size),
            "origin": np.asarray(self.grid.origin, np.float64),
            "map_frame": self.map_frame,
            "time": np.float64(self.time),
            "source": np.asarray(self.source),
            "model": np.asarray(self.model),
            **self.inputs,
            "unfamiliar_score": np.float64(self.unfamiliar_score),
            "unfamiliar_threshold": np.float64(self.unfamiliar_threshold),
        }
        if self.model_var is not None:
            out.update(model_var=self.model_var, model_cvar=self.model_cvar,
                       fallback_weight=self.fallback_weight)  # fmt: skip
        if self.mu is not None:
            out.update(
                mu=self.mu,
                sigma=self.sigma,
                handcrafted_var=self.handcrafted_var,
                handcrafted_cvar=self.handcrafted_cvar,
            )
        return out
