"""Which fallback rule a deployment applies when it has no labels of the place it maps.

Held out, the learned costmap can be worse than the handcrafted map it corrects, and the
labels that recalibration or the online fallback need are rarely there. So ``riskcvar-costmap``
and ``riskcvar-stream`` serve the label-free blend of ``riskcvar.fallback`` by default, with
the rule shipped in the package (``default_rule``): ``var`` / ``cvar`` are the
blend, ``model_var`` / ``model_cvar`` the network's own pair. ``--fallback RULE`` applies
another rule, ``--no-fallback`` the model alone. The blend needs the model's training feature
density (its unfamiliar score) and the handcrafted baseline; without either, the model is
served alone, and the log says why.
"""

from __future__ import annotations

import logging
from pathlib import Path

from riskcvar.deploy.predictor import Predictor
from riskcvar.fallback import FallbackRule, load_rule
from riskcvar.shipped import RULE, SHIPPED

log = logging.getLogger("riskcvar.deploy")


def default_rule(directory: Path = SHIPPED) -> FallbackRule | None:
    """The fallback rule shipped beside the default model (``riskcvar.shipped.RULE``), None
    where none is shipped (a checkout before ``make ship``)."""
    path = directory / RULE
    return load_rule(path) if path.is_file() else None


def deployed_rule(
    predictor: Predictor,
    path: Path | None = None,
    enabled: bool = True,
    baseline: bool = True,
) -> FallbackRule | None:
    """The rule to apply: ``path``'s when given (its needs are checked where it is applied),
    else the shipped one where the model and the outputs allow it; None with ``enabled``
    False or where nothing applies."""
    if not enabled:
        log.info("no fallback (--no-fallback): the model's own VaR / CVaR")
        return None
    if path is not None:
        return load_rule(path)
    why = None
    if predictor.density is None:
        why = f"{predictor.path} carries no training feature density (no unfamiliar score)"
    elif not baseline:
        why = "the handcrafted baseline is off (--no-baseline)"
    rule = default_rule() if why is None else None
    if why is None and rule is None:
        why = "no rule is shipped in this installation"
    if why is not None:
        log.info("no fallback: %s; the model's own VaR / CVaR", why)
        return None
    log.info("fallback: the shipped rule (%s; --no-fallback for the model alone)", rule.source)
    return rule
