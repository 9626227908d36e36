"""Is the never-worse bar's margin real? The 95th pct of (deployed - handcrafted) joint skill at the
tightest cells (SO@0.5, TB@0.3, LC@0.5) for the as-is model (a) and the unfamiliar-score blend
(c1, c3), over bootstrap seeds 0..9 at 400 and 4000 resamples -> robust.md

    python -m experiments.heldout robust logs/sweeps/ood outputs/heldout   # WORK/robust.md
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from riskcvar.io.files import atomic_write_text
from riskcvar.judge import skill_differences

from .common import metrics_rows, rows_of, with_den
from .levers import Levers


def build(sweep: Path, work: Path) -> str:
    study = Levers(sweep, work)
    out = []
    for env, alpha in (("SO", 0.5), ("TB", 0.3), ("LC", 0.5)):
        job = metrics_rows(sweep, env)
        job = job[
            (job.split == "ood") & (job.method == "handcrafted") & np.isclose(job.alpha, alpha)
        ]
        for name in [n for n in study.levers if n[:3] in ("(a)", "(c1", "(c3")]:
            f = study.levers[name](env)
            part = [
                rows_of(s, "deployed", *f(s), env)
                for s in study.samples[env]
                if s["split"] == "test_ood"
            ]
            dep = with_den(sweep, pd.concat(part), env)
            dep = dep[np.isclose(dep.alpha, alpha)]
            rows = pd.concat([job, dep])
            for n_boot in (400, 4000):
                his = [
                    skill_differences(rows, [], "handcrafted", n_boot, seed=s).iloc[0]["hi"]
                    for s in range(10)
                ]
                out.append(
                    {
                        "cell": f"{env}@{alpha:g}",
                        "lever": name[:4],
                        "resamples": n_boot,
                        "seed 0": his[0],
                        "min over seeds 0-9": min(his),
                        "max": max(his),
                    }
                )
            print(out[-1], flush=True)
    t = pd.DataFrame(out)
    table = t.to_markdown(index=False, floatfmt="+.5f")
    atomic_write_text(Path(work) / "robust.md", __doc__.split("\n\n")[0] + ":\n\n" + table + "\n")
    print(table)
    return table
