"""Label-free levers without retraining, leave one environment out on the six sweep runs:
each lever's deployed (VaR, CVaR) on the held-out env's samples, scored exactly as the job
(riskcvar.evaluate.sample_metrics), judged by riskcvar.report.ood (deployed rows)
-> WORK/lever_tables/<lever>_<env>.parquet, WORK/levers[_<lever>].parquet and
WORK/levers_chosen[_<lever>].parquet (the chosen lambdas / rules). Needs WORK/cache/,
WORK/grid.pkl (``grid``) and WORK/features_by_env.npz (``features``).

    python -m experiments.heldout levers logs/sweeps/ood outputs/heldout [--only b1]
    python -m experiments.heldout levers logs/sweeps/ood outputs/heldout --deploy

``--only b1`` judges the levers whose name starts with ``(b1`` (``a``, ``b1`` .. ``b6``,
``c1`` .. ``c4``, ``d1`` .. ``d3``); ``--deploy`` writes instead the rules a deployment would
ship (WORK/deploy_rule_{fz,cvar}.json).
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from riskcvar.evaluate import empirical_risk
from riskcvar.fallback import WEIGHT_GRID, fit_rule, weight_errors
from riskcvar.io.files import atomic_write_text
from riskcvar.report.ood import ood_table

from .common import (
    ALPHAS,
    BAR,
    ENVS,
    cell_type,
    load,
    metrics_rows,
    rows_of,
    with_den,
    write_parquet,
)

BA = ALPHAS[BAR]


def full_alpha(lam_bar):
    """lam at every EVAL_ALPHA (0.05 / 0.95: the nearest bar alpha's)."""
    return np.interp(ALPHAS, BA, lam_bar)[:, None]


def shrink(s, lam):
    """hand + lam (model - hand) per alpha (A, 1) or per cell (P,) or both; [0, 1], C >= V."""
    v = np.clip(s["hvar"] + lam * (s["var"] - s["hvar"]), 0, 1)
    c = np.maximum(np.clip(s["hcvar"] + lam * (s["cvar"] - s["hcvar"]), 0, 1), v)
    return v.astype(np.float32), c.astype(np.float32)


def inputs(s):
    return np.vstack([s["features"][:9], s["components"], s["mu"][None], s["sigma"][None]]).T


def by_lam(lam_bar):
    lam = full_alpha(lam_bar)
    return lambda s: shrink(s, lam)


def by_rule(rule):
    return lambda s: shrink(s, 1 - full_alpha(rule.weight(s["relative"], BA)))


def by_cells(flag):
    """the model where flag(s) is False, the handcrafted map where True."""
    return lambda s: shrink(s, np.where(flag(s), 0.0, 1.0)[None])


Map = Callable[[dict], tuple[np.ndarray, np.ndarray]]


class Levers:
    """The six runs' cached samples, shrink grid and inputs (from WORK), the job's rows (from
    SWEEP), and ``levers``: lever name -> (held-out env -> the deployed map of a sample)."""

    def __init__(self, sweep: Path, work: Path) -> None:
        self.sweep, self.work = Path(sweep), Path(work)
        with open(self.work / "grid.pkl", "rb") as f:
            grid = pickle.load(f)
        self.lams, self.types = grid["lams"], grid["types"]
        self.convex = self.lams <= 1 + 1e-9
        self.all = np.ones(len(self.lams), bool)
        self.gs = {(g["run"], g["split"], g["sample"]): g for g in grid["samples"]}
        self.den = {}
        for env in ENVS:
            j = metrics_rows(self.sweep, env)
            j = j[j.method == "handcrafted"]
            self.den[env] = {
                (s, int(r), round(a, 2)): d
                for s, r, a, d in zip(j.split, j["sample"], j.alpha, j.fz_den, strict=True)
            }
        self.d = {e: self.diff_table(e) for e in ENVS}
        self.dt = {e: self.diff_table(e, by_type=True) for e in ENVS}
        self.dv = {e: self.diff_table(e, "val") for e in ENVS}
        self.x = dict(np.load(self.work / "features_by_env.npz"))
        # (c) the unfamiliar-score rule (riskcvar.fallback.fit_rule), on the joint score / on
        # CVaR error
        self.w = np.asarray(WEIGHT_GRID)
        self.lam_of_w = [int(np.flatnonzero(np.isclose(self.lams, 1 - w))[0]) for w in self.w]
        self.cv = {}
        self.levers: dict[str, Callable[[str], Map]] = {
            "(a) deployed as is (model)": lambda e: (lambda s: (s["var"], s["cvar"])),
            "(b1) global shrink, lam on other 5 envs' held-out (mean)":
                lambda e: by_lam(self.choose(e, "mean")),
            "(b2) per-alpha shrink lam(alpha), other 5 (mean)":
                lambda e: by_lam(self.choose(e, "mean per alpha")),
            "(b3) global shrink, other 5 (maximin)": lambda e: by_lam(self.choose(e, "maximin")),
            "(b4) per-alpha shrink, other 5 (maximin per alpha)":
                lambda e: by_lam(self.choose(e, "maximin per alpha")),
            "(b5) global shrink, lam on the run's ID val split":
                lambda e: by_lam(self.choose(e, "val")),
            "(b6) lam in [0, 2] (extrapolating), other 5 (mean per alpha)":
                lambda e: by_lam(self.choose(e, "mean per alpha", self.all)),
            "(c1) unfamiliar-score blend, rule fitted on the joint score":
                lambda e: by_rule(self.fit_unfamiliar(e, self.samples, "fz")),
            "(c2) unfamiliar-score blend, rule fitted on oracle CVaR error "
            "(riskcvar-study fallback's)":
                lambda e: by_rule(self.fit_unfamiliar(e, self.samples, "cvar")),
            "(c3) as (c1), the held-out env's samples of the other runs' ID split dropped too":
                lambda e: by_rule(self.fit_unfamiliar(e, self.samples, "fz", strict=True)),
            "(c4) as (c2), the held-out env's samples of the other runs' ID split dropped too":
                lambda e: by_rule(self.fit_unfamiliar(e, self.samples, "cvar", strict=True)),
            "(d1) handcrafted where sigma = 0": lambda e: by_cells(lambda s: s["sigma"] <= 1e-6),
            "(d2) handcrafted where an input is outside the training envs' [0.1 %, 99.9 %]":
                self.out_of_range,
            "(d3) shrink per dominant component, lam_T on other 5 (mean)": self.by_types,
        }  # fmt: skip
        self.choice = {
            "(b1": ("mean", self.convex), "(b2": ("mean per alpha", self.convex),
            "(b3": ("maximin", self.convex), "(b4": ("maximin per alpha", self.convex),
            "(b5": ("val", self.convex), "(b6": ("mean per alpha", self.all),
        }  # fmt: skip
        self.samples = {e: load(self.work, e)["samples"] for e in ENVS}

    def diff_table(self, run, split="test_ood", by_type=False):
        """D[lam, a(, T)]: skill difference lam-map - handcrafted on run's split (ood: job's
        fz_den; val: relative to the handcrafted score sum, no reference needed)."""
        gs = [g for k, g in self.gs.items() if k[0] == run and k[1] == split]
        fz = np.stack([g["fz"][:, BAR] for g in gs])  # (N, L, A, T)
        fz = fz if by_type else fz.sum(-1)
        if split == "test_ood":
            den = np.array(
                [[self.den[run][("ood", g["sample"], round(a, 2))] for a in BA] for g in gs]
            )
            den = den.sum(0)
        else:
            den = fz[:, 0].sum(0) if not by_type else fz[:, 0].sum((0, -1))[:, None]
        tot = fz.sum(0)  # (L, A(, T))
        return (tot[0][None] - tot) / (den[None] if not by_type else den.reshape(1, -1, 1))

    def choose(self, target, rule, allowed=None):
        """lam per bar alpha (A,) chosen on the other five envs' held-out samples (or target's
        val)."""
        allowed = self.convex if allowed is None else allowed
        lams = self.lams
        idx = np.flatnonzero(allowed)
        others = [e for e in ENVS if e != target]
        stack = np.stack([self.d[e] for e in others])[:, idx]  # (F, L', A)
        if rule == "mean":
            best = idx[stack.mean((0, 2)).argmax()]
            return np.full(len(BA), lams[best])
        if rule == "mean per alpha":
            return lams[idx[stack.mean(0).argmax(0)]]
        if rule == "maximin":
            return np.full(len(BA), lams[idx[stack.min((0, 2)).argmax()]])
        if rule == "maximin per alpha":
            return lams[idx[stack.min(0).argmax(0)]]
        if rule == "val":
            return np.full(len(BA), lams[idx[self.dv[target][idx].mean(1).argmax()]])
        if rule == "val per alpha":
            return lams[idx[self.dv[target][idx].argmax(0)]]
        raise ValueError(rule)

    def choose_types(self, target):
        """lam per cell type (global over alpha), mean rule on the other five (additive in
        types)."""
        idx = np.flatnonzero(self.convex)
        others = [e for e in ENVS if e != target]
        stack = np.stack([self.dt[e] for e in others])[:, idx]  # (F, L', A, T)
        return self.lams[idx[stack.mean((0, 2)).argmax(0)]]  # (T,)

    def training_range(self, target, q=0.001):
        other = np.concatenate([self.x[k] for k in ENVS if k != target])
        return np.quantile(other, [q, 1 - q], axis=0)

    def fz_curves(self, g):
        """(W, A) mean joint score per term of the blend with handcrafted weight w."""
        fz = g["fz"][:, BAR].sum(-1)[self.lam_of_w]
        return fz / max(g["n"].sum(), 1)

    def cvar_curves(self, env, s):
        key = (env, s["split"], s["row"])
        if key not in self.cv:
            lab = s["labels"].astype(np.float64)
            allk = np.isfinite(lab).all(0)
            o = empirical_risk(lab[:, allk], BA)[1]
            self.cv[key] = (
                weight_errors(s["cvar"][BAR][:, allk], s["hcvar"][BAR][:, allk], o),
                allk.sum(),
            )
        return self.cv[key]

    def fit_unfamiliar(self, target, samples, score, strict=False):
        """strict: also drop the target environment's own samples from the other runs' test_id
        (riskcvar-study fallback keeps them: it drops the target run only)."""
        pts = [
            (env, s)
            for env in ENVS
            if env != target
            for s in samples[env]
            if s["split"] in ("test_ood", "test_id") and not (strict and s["env"] == target)
        ]
        rel = np.array([s["relative"] for _, s in pts])
        if score == "fz":
            gs = [self.gs[(env, s["split"], s["row"])] for env, s in pts]
            curves = np.stack([self.fz_curves(g) for g in gs])
            cells = np.array([g["n"].sum() for g in gs])
        else:
            cc = [self.cvar_curves(env, s) for env, s in pts]
            curves, cells = np.stack([c for c, _ in cc]), np.array([n for _, n in cc], float)
        groups = np.array([f"{env}/{s['split']}" for env, s in pts])
        return fit_rule(tuple(BA), rel, curves, cells, groups)

    def out_of_range(self, target):
        rng = self.training_range(target)
        return by_cells(lambda s: ((inputs(s) < rng[0]) | (inputs(s) > rng[1])).any(1))

    def by_types(self, target):
        lt = self.choose_types(target)
        return lambda s: shrink(s, lt[cell_type(s)][None])

    def judge(self, name, env):
        """Lever ``name`` on held-out env ``env``: its row of levers.parquet and its
        ``ood_table``."""
        f = self.levers[name](env)
        part = [
            rows_of(s, "deployed", *f(s), env)
            for s in self.samples[env]
            if s["split"] == "test_ood"
        ]
        dep = with_den(self.sweep, pd.concat(part), env)
        job = metrics_rows(self.sweep, env)
        job = job[(job.split == "ood") & job.method.isin(["model", "handcrafted"])]
        t = ood_table(pd.concat([job.assign(run_dir=env), dep.assign(run_dir=env)]))
        per, over = t[t.alpha.notna()], t[t.alpha.isna()].iloc[0]
        row = {
            "lever": name, "env": env, "pooled diff": over.diff_deployed,
            "pooled 5 %": over.lo_deployed, "min over alpha of 95 %": per.hi_deployed.min(),
            "at alpha": per.alpha[per.hi_deployed.idxmin()],
            "max calibration error": over.calibration_deployed,
        }  # fmt: skip
        return row, t

    def run(self, only=None):
        """Judge every lever (those whose name starts with ``only``) on every env."""
        tables = self.work / "lever_tables"
        tables.mkdir(parents=True, exist_ok=True)
        rows, chosen = [], []
        for name in self.levers:
            if only and not name.startswith(only):
                continue
            for env in ENVS:
                row, t = self.judge(name, env)
                rows.append(row)
                per, over = t[t.alpha.notna()], t[t.alpha.isna()].iloc[0]
                write_parquet(
                    tables / f"{name[1:3].strip(')')}_{env}.parquet", t.assign(lever=name)
                )
                print(
                    name,
                    env,
                    f"{over.lo_deployed:+.4f} {per.hi_deployed.min():+.4f} "
                    f"{over.calibration_deployed:.3f}",
                    flush=True,
                )
                if name[:3] in self.choice:
                    lam = self.choose(env, *self.choice[name[:3]])
                    chosen.append(
                        {
                            "lever": name,
                            "env": env,
                            **{f"{a:g}": x for a, x in zip(BA, lam, strict=True)},
                        }
                    )
                if name.startswith("(d3"):
                    types = dict(zip(self.types, self.choose_types(env), strict=True))
                    chosen.append({"lever": name, "env": env, **types})
                if name.startswith("(c"):
                    r = self.fit_unfamiliar(
                        env,
                        self.samples,
                        "fz" if name[:3] in ("(c1", "(c3") else "cvar",
                        strict=name[:3] in ("(c3", "(c4"),
                    )
                    chosen.append(
                        {
                            "lever": name,
                            "env": env,
                            **{
                                f"w@{a:g} r={x:g}": float(r.weight(x, a))
                                for x in (0.5, 1.0, 3.0)
                                for a in (0.1, 0.5, 0.9)
                            },
                            "rule": json.dumps(r.to_dict()),
                        }
                    )
        tag = "_" + only.strip("()") if only else ""
        write_parquet(self.work / f"levers{tag}.parquet", pd.DataFrame(rows))
        write_parquet(self.work / f"levers_chosen{tag}.parquet", pd.DataFrame(chosen))

    def deploy_rules(self):
        """The rules a deployment would ship: fitted on all six runs' samples (no env held
        out), on the joint score (as c1) and on the oracle CVaR error (as c2)
        -> WORK/deploy_rule_{fz,cvar}.json."""
        for score in ("fz", "cvar"):
            r = self.fit_unfamiliar(None, self.samples, score)
            atomic_write_text(
                self.work / f"deploy_rule_{score}.json", json.dumps(r.to_dict(), indent=1)
            )
            print(score, r)
