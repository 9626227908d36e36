"""Where a model's VaR / CVaR errors against the K draws come from, beside the handcrafted
Gaussian's: the known cells of a test split bucketed by the handcrafted sigma (0: the certain,
mostly lethal cells) and by whether the draws agree; ``--by-component`` splits the certain
cells by the component that makes them lethal (the collision component, whose obstacle position
the Gaussian's sigma does not carry, or the terrain's).

    python -m experiments.error_buckets RUN/checkpoints/last.ckpt --data data/small [--alpha 0.1]
        [--split test_worlds] [--by-component]

Prints each bucket's share of the cells, its contribution to the pooled errors of both
methods, and the per-cell VaR error (the README's table under "Where the errors at low alpha
come from").
"""

from __future__ import annotations

import argparse

import numpy as np
from tqdm import tqdm

from riskcvar.channels import HANDCRAFTED_COMPONENTS
from riskcvar.data.datamodule import CostmapDataModule, SampleSet
from riskcvar.deploy.predictor import load_checkpoint
from riskcvar.evaluate import oracle_risk
from riskcvar.models.heads import CertainResidualCVaRHead
from riskcvar.risk import handcrafted_var_cvar
from riskcvar.training.val_calibration import sample_var_cvar

#: the handcrafted sigma at or below which a cell counts as certain (the certain head's)
CERTAIN_SIGMA = CertainResidualCVaRHead.CERTAIN_SIGMA
BUCKETS = ("sigma 0, draws equal", "sigma 0, draws spread", "sigma > 0, draws equal",
           "sigma > 0, draws spread")  # fmt: skip
#: the collision component's index in the stored components (``riskcvar.channels``)
COLLISION = HANDCRAFTED_COMPONENTS.index("collision")


def bucket_errors(
    ckpt_path: str, root: str, alpha: float, split: str, by_component: bool = False
) -> dict[str, np.ndarray]:
    """Per bucket: [cells, |hc VaR - oracle|, |model VaR - oracle|, the same for CVaR] sums;
    ``by_component``: the two certain buckets split into lethal by collision / by terrain."""
    ckpt = load_checkpoint(ckpt_path)
    net = ckpt.net
    dm = CostmapDataModule(root=root)
    dm.setup()
    sums: dict[str, np.ndarray] = {}
    for s in tqdm(SampleSet(dm.data, dm.rows[split]), desc=f"{split} at {alpha:g}"):
        labels, mask = s["labels"].numpy(), s["mask"][0].numpy()
        oracle = oracle_risk(labels, mask, np.array([alpha]))
        idx = np.flatnonzero((mask > 0.5).ravel())[oracle.cells]
        draws = labels.reshape(labels.shape[0], -1)[:, idx]
        mu, sigma = s["mu"][0].numpy().ravel()[idx], s["sigma"][0].numpy().ravel()[idx]
        hv, hc = handcrafted_var_cvar(mu, sigma, alpha, net.support, net.atom_snap)
        mv, mc = (x[0].ravel()[idx] for x in sample_var_cvar(net, s, np.array([alpha])))
        agree = draws.max(0) == draws.min(0)
        certain = sigma <= CERTAIN_SIGMA
        masks = dict(zip(BUCKETS, (certain & agree, certain & ~agree, ~certain & agree,
                                   ~certain & ~agree), strict=True))  # fmt: skip
        if by_component:
            if "components" not in s:
                raise SystemExit(f"{root}: its samples store no components (generate it again)")
            collision = s["components"][COLLISION].numpy().ravel()[idx] >= 1.0 - 1e-6
            for name in BUCKETS[:2]:
                m = masks.pop(name)
                masks[f"{name}, lethal by collision"] = m & collision
                masks[f"{name}, lethal by terrain"] = m & ~collision
        for name, m in masks.items():
            ov, oc = oracle.var[0][m], oracle.cvar[0][m]
            row = np.array([m.sum(), np.abs(hv[m] - ov).sum(), np.abs(mv[m] - ov).sum(),
                            np.abs(hc[m] - oc).sum(), np.abs(mc[m] - oc).sum()])  # fmt: skip
            sums[name] = sums.get(name, np.zeros(5)) + row
    return sums


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint")
    p.add_argument("--data", default="data/small", help="the dataset the run was tested on")
    p.add_argument("--alpha", type=float, default=0.1)
    p.add_argument("--split", default="test_worlds", help="test_worlds | test_id | val")
    p.add_argument("--by-component", action="store_true",
                   help="split the certain cells by the component making them lethal")  # fmt: skip
    args = p.parse_args(argv)
    sums = bucket_errors(args.checkpoint, args.data, args.alpha, args.split, args.by_component)
    total = sum(v[0] for v in sums.values())
    print("| cells | share | VaR error: handcrafted / model | CVaR error: handcrafted / model "
          "| VaR error per cell |\n|---|---:|---:|---:|---:|")  # fmt: skip
    for name, (n, hv, mv, hc, mc) in sums.items():
        per = f"{hv / n:.3f} / {mv / n:.3f}" if n else ""
        print(
            f"| {name} | {n / total:.3f} | {hv / total:.4f} / {mv / total:.4f} | "
            f"{hc / total:.4f} / {mc / total:.4f} | {per} |"
        )
    s = sum(sums.values())
    print(
        f"| all | 1 | {s[1] / total:.4f} / {s[2] / total:.4f} | {s[3] / total:.4f} / "
        f"{s[4] / total:.4f} | |"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
