"""``riskcvar-generate [overrides]``: generate a synthetic dataset (``conf/generate.yaml``:
``data=small`` by default, ``data=paper``, ``data=medium``, ``data=tiny``; any key, e.g.
``data.workers=1 data.root=/tmp/d``) and print its per-environment summary. An interrupted
run resumes where it stopped (``riskcvar.data.generate``)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from riskcvar.cli import run_command
from riskcvar.conf_schemas import CONF_DIR, register
from riskcvar.data.generate import generate, per_environment


@hydra.main(version_base=None, config_path=str(CONF_DIR), config_name="generate")
def _hydra_main(cfg: DictConfig) -> None:
    def work() -> None:
        manifest = generate(cfg.data)
        print(per_environment(manifest).to_string(float_format=lambda v: f"{v:.3f}"))

    run_command("riskcvar-generate", work)


def main() -> None:
    """The schemas registered (``riskcvar.conf_schemas``), then Hydra."""
    register()
    _hydra_main()


if __name__ == "__main__":
    main()
