"""The robot a deployed costmap is for: the model's (the cost config its labels were made
with, recorded in the checkpoint or ONNX file), unless the user names another.

A model knows one robot's limits: a Husky model's CVaR is lethal at a 0.12 m step, a Spot
model's at 0.3 m. The handcrafted baseline beside it should be computed for the same robot, so
``riskcvar-costmap`` takes the model's by default, and says so when ``--cost`` names another:
the two maps would then judge the terrain for different robots.
"""

from __future__ import annotations

import logging
from pathlib import Path

from riskcvar.config import CONF_DIR, differences
from riskcvar.cost import CostConfig
from riskcvar.deploy.predictor import Predictor
from riskcvar.models.metadata import load_section

log = logging.getLogger("riskcvar.deploy")

#: Where the shipped robots' cost configs live (``--cost husky`` is ``COST_DIR / husky.yaml``).
COST_DIR = CONF_DIR / "cost"
#: Fields the input's sensor sets, whoever the robot is (``riskcvar-costmap`` replaces them
#: from the cloud's sensor pose and beam spacing): not a difference of robots.
SENSOR_FIELDS = (
    "robot.sensor_height",
    "robot.sensor_beam_spacing_deg",
    "robot.sensor_beam_elevations_deg",
)


def shipped_robots() -> list[str]:
    """Names of the cost configs under ``conf/cost/`` (``spot``, ``husky``, ...)."""
    return sorted(p.stem for p in COST_DIR.glob("*.yaml"))


def cost_source(name: str | Path) -> Path:
    """A cost config's file: ``name`` itself when it exists, else a shipped robot's name
    (``husky`` -> ``conf/cost/husky.yaml``); an error naming both otherwise."""
    path = Path(name)
    if path.is_file():
        return path
    shipped = COST_DIR / f"{path.name}.yaml"
    if path.suffix == "" and path.parent == Path(".") and shipped.is_file():
        return shipped
    raise FileNotFoundError(
        f"no cost config {name}: give a file (conf/cost/*.yaml, a dataset.yaml, a "
        f".ckpt) or a shipped robot ({', '.join(shipped_robots())})"
    )


def describe(cost: CostConfig) -> str:
    """The robot in one line: size and lethal limits."""
    r = cost.robot
    return (
        f"{r.length:g} x {r.width:g} m, clearance {r.body_clearance:g} m, step {r.max_step:g} m,"
        f" drop {r.max_drop:g} m, slope {r.max_slope_deg:g} deg"
    )


def baseline_cost(predictor: Predictor, cost: str | Path | None = None) -> CostConfig:
    """The handcrafted baseline's cost config: ``cost``'s when given (a file or a shipped
    robot's name; a warning names where it differs from the model's robot), else the model's
    robot, else -- a model that records none -- the defaults (Spot)."""
    model = predictor.cost
    if cost is None:
        if model is None:
            log.info("the model records no robot: the baseline is for Spot (the defaults)")
            return CostConfig()
        log.info("baseline for the model's robot: %s", describe(model))
        return model
    path = cost_source(cost)
    chosen = load_section(CostConfig, path, "cost")
    if model is not None:
        changed = differences(model, chosen, ignore=SENSOR_FIELDS)
        if changed:
            keys = sorted(changed, key=lambda k: (not k.startswith("robot."), k))  # limits first
            shown = ", ".join(f"{k} {changed[k][0]} -> {changed[k][1]}" for k in keys[:6])
            more = f" and {len(changed) - 6} more" if len(changed) > 6 else ""
            log.warning(
                "--cost %s is another robot than the model's (%s%s): the baseline and the "
                "learned costmap judge the terrain for different robots",
                path,
                shown,
                more,
            )
    return chosen
