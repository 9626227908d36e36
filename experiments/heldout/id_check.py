"""The unfamiliar-score blend (c1, c3) on each sweep run's own ID test split (test_id: the other
five environments' random-split samples): does it change the in-distribution judgement?
Per run: the smallest 5th pct over alpha 0.1..0.9 of (map - handcrafted) joint skill and the
largest calibration error, for the model and the blend -> id_check.md

    python -m experiments.heldout id-check logs/sweeps/ood outputs/heldout   # WORK/id_check.md
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from riskcvar.evaluate import pooled
from riskcvar.io.files import atomic_write_text
from riskcvar.judge import BAR_RANGE, skill_differences

from .common import ENVS, metrics_rows, rows_of, with_den
from .levers import Levers


def build(sweep: Path, work: Path) -> str:
    study = Levers(sweep, work)
    out = []
    for env in ENVS:
        job = metrics_rows(sweep, env)
        job = job[(job.split == "id") & job.method.isin(["model", "handcrafted"])]
        parts = [job]
        for name in [n for n in study.levers if n[:3] in ("(c1", "(c3")]:
            f = study.levers[name](env)
            rows = [
                rows_of(s, name[1:3], *f(s), env)
                for s in study.samples[env]
                if s["split"] == "test_id"
            ]
            parts.append(with_den(sweep, pd.concat(rows), env))
        rows = pd.concat(parts)
        rows = rows[rows.alpha.between(*BAR_RANGE)]
        d = skill_differences(rows, ["alpha"], "handcrafted")
        st = pooled(rows, ["method", "alpha"]).reset_index()
        st["cal"] = (st.implied_alpha_rand - st.alpha).abs()
        for m in ("model", "c1", "c3"):
            dm = d[d.method == m]
            out.append(
                {
                    "run (held out)": env,
                    "map": m,
                    "n": int(dm.n_samples.iloc[0]),
                    "min 5 % over alpha": dm.lo.min(),
                    "at": dm.alpha[dm.lo.idxmin()],
                    "alphas with 5 % > 0": f"{int((dm.lo > 0).sum())} of {len(dm)}",
                    "max calibration error": st[st.method == m].cal.max(),
                }
            )
        print(out[-3:], flush=True)
    t = pd.DataFrame(out)
    table = t.to_markdown(index=False, floatfmt=".4f")
    atomic_write_text(Path(work) / "id_check.md", __doc__.split("\n\n")[0] + ":\n\n" + table + "\n")
    print(table)
    return table
