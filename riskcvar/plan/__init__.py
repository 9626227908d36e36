"""Planning on the costmaps, judged by the truth: ``riskcvar-plan DIR``."""

from riskcvar.plan.config import PlanConfig
from riskcvar.plan.planner import path_length, plan, plan_costs
from riskcvar.plan.score import lethal_zone, score_path

__all__ = ["PlanConfig", "lethal_zone", "path_length", "plan", "plan_costs", "score_path"]
