"""Choose ``model.atom_snap``: a checkpoint's VaR snapped onto the atoms 0 and 1 within each of
a few distances, and the randomized implied alpha and the VaR / CVaR errors against the K
draws that result, on one split (the validation split to choose, a test split to check).

    python -m experiments.atom_snap RUN/checkpoints/last.ckpt --data data/small [--split val]

The model runs once per sample at alpha 0.1 .. 0.9; each snap is then applied to its outputs
(``riskcvar.risk.project_onto_support``), so the table costs one pass over the split.
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from riskcvar.calibrate import randomized_terms
from riskcvar.data.datamodule import CostmapDataModule, SampleSet
from riskcvar.deploy.predictor import load_checkpoint
from riskcvar.evaluate import TIE_TOLERANCE, oracle_risk
from riskcvar.risk import project_onto_support
from riskcvar.training.val_calibration import sample_var_cvar

ALPHAS = np.round(np.arange(0.1, 0.91, 0.1), 2)
SNAPS = (0.0, 0.02, 0.03, 0.04, 0.05, 0.06, 0.08)


def snap_table(ckpt_path: str, root: str, split: str) -> list[tuple[float, np.ndarray, ...]]:
    """Per snap: (snap, implied alpha (A,), VaR error (A,), CVaR error (A,)), pooled."""
    net = load_checkpoint(ckpt_path).net
    support = net.support or (0.0, 1.0)
    dm = CostmapDataModule(root=root)
    dm.setup()
    below = {e: np.zeros(len(ALPHAS)) for e in SNAPS}
    err_v = {e: np.zeros(len(ALPHAS)) for e in SNAPS}
    err_c = {e: np.zeros(len(ALPHAS)) for e in SNAPS}
    n_draws = n_cells = 0.0
    net.atom_snap = 0.0  # the raw projection; each snap is applied below
    for s in tqdm(SampleSet(dm.data, dm.rows[split]), desc=split):
        var, cvar = sample_var_cvar(net, s, ALPHAS)
        labels, mask = s["labels"].numpy(), s["mask"][0].numpy()
        oracle = oracle_risk(labels, mask, ALPHAS)
        idx = np.flatnonzero((mask > 0.5).ravel())[oracle.cells]
        for e in SNAPS:
            v, c = project_onto_support(var, cvar, support, e)
            b, n = randomized_terms(labels, mask, v, ALPHAS, TIE_TOLERANCE)
            below[e] += b
            err_v[e] += np.abs(v.reshape(len(ALPHAS), -1)[:, idx] - oracle.var).sum(1)
            err_c[e] += np.abs(c.reshape(len(ALPHAS), -1)[:, idx] - oracle.cvar).sum(1)
        n_draws += n
        n_cells += len(idx)
    return [(e, below[e] / n_draws, err_v[e] / n_cells, err_c[e] / n_cells) for e in SNAPS]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--data", default="data/small")
    p.add_argument("--split", default="val", help="val | test_worlds | test_id")
    args = p.parse_args(argv)
    print("| snap | calibration (max over 0.1..0.9) | VaR error @0.1 / mean | CVaR error @0.1 / "
          "mean |\n|---:|---:|---:|---:|")  # fmt: skip
    for e, implied, ev, ec in snap_table(args.checkpoint, args.data, args.split):
        print(
            f"| {e:g} | {np.abs(implied - ALPHAS).max():.3f} | {ev[0]:.4f} / {ev.mean():.4f} | "
            f"{ec[0]:.4f} / {ec.mean():.4f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
