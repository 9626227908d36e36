"""The names reports give methods: a model by its loss, the handcrafted baseline by itself."""

from __future__ import annotations

LOSS_LABELS = {"cvar": "CVaR model (l1 fit)", "cvar_mean": "CVaR model (mean fit)",
               "empirical_risk": "CVaR model (empirical risk fit)", "l1": "L1 model",
               "gaussian_nll": "Gaussian NLL model"}  # fmt: skip


def method_label(method: str, loss: str) -> str:
    """``handcrafted``, or the label of the model's ``loss`` (``LOSS_LABELS``)."""
    if method == "handcrafted":
        return "handcrafted"
    return LOSS_LABELS.get(str(loss), f"{loss} model")
