"""The risk costmaps of one robot-frame cloud: mapped once, then one costmap per alpha.

Only the network's VaR / CVaR pass, the handcrafted baseline's Gaussian VaR / CVaR at the
alpha image and the fallback blend depend on alpha; the mapping (``build_map``), the
handcrafted costmap (``costmap``, the slowest stage) and the unfamiliar-terrain score do not,
so ``risk_costmaps`` runs them once for all its alphas. ``riskcvar-costmap``
(``riskcvar.commands.costmap``) and the stream (``riskcvar.deploy.stream``) call it.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from time import perf_counter
from typing import Any

import numpy as np

from riskcvar.alpha import alpha_image, parse_alpha
from riskcvar.cost import CostConfig, costmap
from riskcvar.deploy.predictor import Predictor
from riskcvar.deploy.result import RiskCostmap
from riskcvar.fallback import FallbackRule, blend
from riskcvar.io.pointcloud import PointCloud
from riskcvar.mapping import MappingConfig, build_map

log = logging.getLogger("riskcvar.deploy")


def risk_costmaps(
    cloud: PointCloud,
    predictor: Predictor,
    alphas: Sequence[float | str],
    cost: CostConfig | None = None,
    *,
    pose_sigma: float | None = None,
    map_frame: np.ndarray | None = None,
    time: float = float("nan"),
    source: str = "",
    timings: dict[str, float] | None = None,
    fallback: FallbackRule | None = None,
) -> list[RiskCostmap]:
    """One costmap per alpha of ``alphas`` (in order) of a robot-frame cloud: mapped once with
    the predictor's mapping config (``pose_sigma``: its own unless given), the handcrafted
    costmap (``cost`` given) and the unfamiliar-terrain score once, then per alpha the model's
    VaR / CVaR, the baseline's at the same alpha image and (``fallback``: needs ``cost`` and
    the model's feature density) the blend of the two as the deployed ``var`` / ``cvar``. A
    model that reads the handcrafted mu and sigma needs ``cost``: the training data's nominal
    robot. Each result equals a
    one-alpha call's; the per-cloud arrays (known, elevation, mu, sigma) are shared by the
    results, not copied.

    ``timings``, when given, receives the cloud's stage times (s), each stage once:
    ``build_map``'s, ``handcrafted`` (the costmap) and ``network`` -- the unfamiliar score's
    pass plus the VaR / CVaR pass of every alpha, summed. Their sum is what the cloud cost,
    all its results together (the stream's one sample, ``riskcvar.deploy.stream``)."""
    alphas = [parse_alpha(a) for a in alphas]
    if not alphas:
        raise ValueError("risk_costmaps needs at least one alpha")
    if fallback is not None and (cost is None or predictor.density is None):
        raise ValueError(f"{predictor.path}: the fallback blend needs the handcrafted baseline "
                         "and a model that carries its training feature density")  # fmt: skip
    if predictor.handcrafted_inputs and cost is None:
        raise ValueError(f"{predictor.path}: the model reads the handcrafted costmap: give its "
                         "cost config")  # fmt: skip
    mapping: MappingConfig = predictor.mapping
    products = build_map(cloud, mapping, pose_sigma, voxels=predictor.needs_voxels,
                         timings=timings)  # fmt: skip
    known = products.elevation.known
    if not known.any():
        log.warning(
            "no known cells: the cloud has no ground points inside the %g m grid",
            mapping.grid.extent,
        )
    t0 = perf_counter()
    base = costmap(products.elevation, products.obstacles, cost) if cost is not None else None
    handcrafted = None
    if predictor.handcrafted_inputs:  # the component stack is a copy: only for models reading it
        components = (base.component_stack(),) if predictor.handcrafted_components else ()
        handcrafted = (base.mu, base.sigma, *components)
    t1 = perf_counter()
    score = predictor.unfamiliar_score(products.features, known, products.voxels, handcrafted)
    network = perf_counter() - t1
    threshold = float("nan") if predictor.density is None else predictor.density.threshold
    nan = np.float32(np.nan)
    elevation = np.where(known, products.elevation.mean, nan).astype(np.float32)
    results = []
    for alpha in alphas:
        img = alpha_image(alpha, mapping.grid)
        t2 = perf_counter()
        var, cvar = predictor.var_cvar(products.features, known, img, products.voxels,
                                       handcrafted)  # fmt: skip
        network += perf_counter() - t2
        var, cvar = np.where(known, var, nan), np.where(known, cvar, nan)
        result = RiskCostmap(
            mapping.grid,
            str(alpha),
            img,
            var,
            cvar,
            known,
            elevation,
            None if base is None else base.mu,
            None if base is None else base.sigma,
            None if base is None else np.clip(base.var(img), 0, 1).astype(np.float32),
            None if base is None else np.clip(base.cvar(img), 0, 1).astype(np.float32),
            np.eye(4) if map_frame is None else map_frame,
            time,
            source,
            str(predictor.path),
            unfamiliar_score=score,
            unfamiliar_threshold=threshold,
        )
        if fallback is not None and known.any():
            _add_fallback(result, fallback, img)
        _log_summary(result, len(alphas) > 1)
        results.append(result)
    if timings is not None:
        timings.update(handcrafted=t1 - t0, network=network)
    if results[0].unfamiliar:
        log.warning("unfamiliar terrain: score %.1f above the model's threshold %.1f (the %g "
                    "quantile of its validation scans): the learned costmap extrapolates here",
                    score, threshold, predictor.density.quantile)  # fmt: skip
    return results


def risk_costmap(
    cloud: PointCloud,
    predictor: Predictor,
    alpha: float | str,
    cost: CostConfig | None = None,
    **options: Any,
) -> RiskCostmap:
    """The costmap of a robot-frame cloud at one alpha: ``risk_costmaps`` with one alpha (the
    same keyword options)."""
    return risk_costmaps(cloud, predictor, [alpha], cost, **options)[0]


def _add_fallback(result: RiskCostmap, fallback: FallbackRule, img: np.ndarray) -> None:
    """``var`` / ``cvar`` become the blend of the learned and handcrafted pairs at the rule's
    weight for the scan's relative unfamiliar score and the alpha image (NaN off the known
    cells); the learned pair moves to ``model_var`` / ``model_cvar``."""
    known, nan = result.known, np.float32(np.nan)
    relative = result.unfamiliar_score / result.unfamiliar_threshold
    w = fallback.weight(relative, img).astype(np.float32)
    pair = blend((result.var, result.cvar), (result.handcrafted_var, result.handcrafted_cvar),
                 np.where(known, w, 0))  # fmt: skip
    result.model_var, result.model_cvar = result.var, result.cvar
    result.var, result.cvar = (np.where(known, x, nan) for x in pair)
    result.fallback_weight = np.where(known, w, nan)


def _log_summary(result: RiskCostmap, name_alpha: bool) -> None:
    """One line per costmap: size, known share, mean CVaR (and the baseline's), the score."""
    g, known = result.grid, result.known
    at = f" at alpha {result.alpha_spec}" if name_alpha else ""
    summary = f"costmap{at}: {g.size} x {g.size} cells, {known.mean():.0%} known"
    if known.any():
        summary += f"; mean CVaR {np.nanmean(result.cvar):.3f}"
        if result.handcrafted_cvar is not None:
            summary += f", handcrafted {np.nanmean(result.handcrafted_cvar):.3f} (known cells)"
        if np.isfinite(result.unfamiliar_score):
            summary += (f"; unfamiliar-terrain score {result.unfamiliar_score:.1f} "
                        f"(threshold {result.unfamiliar_threshold:.1f})")  # fmt: skip
    log.info(summary)
