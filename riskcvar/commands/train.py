"""``riskcvar-train [overrides]``: train and test one costmap model (``conf/train.yaml``).

Hydra composes ``conf/train.yaml`` with the overrides (``-m`` for a multirun over any key:
``riskcvar-train -m data.holdout=SA,SO``); ``riskcvar.job.run`` builds the data,
model, trainer and loggers, fits, tests the model and the handcrafted baseline, and prints the
judge's table (``riskcvar.judge``). ``ckpt_path=last`` resumes a run.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from riskcvar.cli import run_command
from riskcvar.conf_schemas import CONF_DIR, register
from riskcvar.job import run


@hydra.main(config_path=str(CONF_DIR), config_name="train", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    run_command("riskcvar-train", lambda: run(cfg))


def main() -> None:
    """The schemas registered, then Hydra (which reads ``sys.argv``)."""
    register()
    _hydra_main()


if __name__ == "__main__":
    main()
