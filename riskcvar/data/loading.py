"""The part of a ``data`` config that the training DataModule takes, not the dataset: one
``conf/data/*.yaml`` configures both (``riskcvar.conf_schemas.DataNode`` is the two
dataclasses together), and ``riskcvar.data.generate.data_config`` refuses any key that is
neither (a misspelt one). A light module, so generation need not import the DataModule (which
imports generation); a test holds it to ``CostmapDataModule``'s arguments, whose defaults come
from here."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any


@dataclass
class LoadingConfig:
    """How a dataset is split and loaded: ``holdout`` an environment id for the
    leave-one-environment-out test (None: the random split), ``fractions`` train / val / test,
    ``generate_if_missing`` whether training first generates a missing dataset,
    ``reference_values`` how many training label values the constant-risk reference pools,
    ``cache_mb`` how many MB of decoded samples stay in memory between epochs (0: none),
    ``name`` a label for reports."""

    holdout: str | None = None
    batch_size: int = 4
    num_workers: int = 0
    fractions: list[float] = field(default_factory=lambda: [0.9, 0.05, 0.05])
    generate_if_missing: bool = True
    reference_values: int = 2_000_000
    cache_mb: int = 4096
    name: str | None = None


#: The DataModule's arguments: LoadingConfig's fields and ``split_seed``, which training sets to
#: the run's seed (a data config does not hold it).
LOADING_KEYS: tuple[str, ...] = (*(f.name for f in dataclasses.fields(LoadingConfig)), "split_seed")


def holdout_env(holdout: Any) -> str | None:
    """The held-out environment of a ``data.holdout`` value, None for the random split (also
    for the strings a command line gives for null)."""
    return None if holdout in (None, "", "None", "null") else str(holdout)
