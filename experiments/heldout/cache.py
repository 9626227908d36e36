"""Cache, per sweep run and split (test_ood, test_id, val), each sample's known cells:
model and handcrafted (VaR, CVaR) at EVAL_ALPHAS (exactly as the job scores them: handcrafted
with the net's support and atom_snap; no calibration), label draws, truth, mu, sigma,
components, the 10 BEV features, grid position, known 8-neighbours, and the per-sample
unfamiliar relative score (the checkpoint's input density) -> WORK/cache/<env>.pkl (a run
already cached is skipped).

    python -m experiments.heldout cache logs/sweeps/ood outputs/heldout
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from scipy.ndimage import convolve

from riskcvar.alpha import EVAL_ALPHAS
from riskcvar.data.datamodule import SampleSet, split_rows
from riskcvar.data.store import Dataset
from riskcvar.deploy.predictor import load_checkpoint
from riskcvar.risk import handcrafted_var_cvar
from riskcvar.studies.sweep import finished_runs
from riskcvar.training.val_calibration import sample_var_cvar
from riskcvar.unfamiliar import sample_vector

from .common import cache_dir, write_pickle


def build(sweep: Path, work: Path) -> None:
    torch.set_num_threads(1)
    out = cache_dir(work)
    out.mkdir(parents=True, exist_ok=True)
    alphas = np.asarray(EVAL_ALPHAS)
    for run, env, root in finished_runs(Path(sweep)):
        dest = out / f"{env}.pkl"
        if dest.is_file():
            continue
        t0 = time.time()
        cfg = OmegaConf.load(run / ".hydra" / "config.yaml")
        seed = int(OmegaConf.select(cfg, "seed", default=0))
        ckpt = load_checkpoint(run / "checkpoints" / "last.ckpt")
        net = ckpt.net.eval()
        data = Dataset(root, verify=False)
        man = data.manifest
        held = man["heldout_world"].to_numpy(bool) if "heldout_world" in man else None
        splits = split_rows(man["environment"].to_numpy(), env, seed, heldout_world=held)
        rec = {
            "env": env,
            "run": str(run),
            "support": net.support,
            "atom_snap": net.atom_snap,
            "threshold": ckpt.density.threshold if ckpt.density else None,
            "samples": [],
        }
        for split in ("test_ood", "test_id", "val"):
            items = SampleSet(data, splits[split])
            for i in range(len(items)):
                s = items[i]
                m = s["mask"][0].numpy() > 0.5
                with torch.no_grad():
                    var, cvar = sample_var_cvar(net, s, alphas)
                mu, sigma = s["mu"][0].numpy(), s["sigma"][0].numpy()
                hv, hc = handcrafted_var_cvar(
                    mu[None], sigma[None], alphas[:, None, None], net.support, net.atom_snap
                )
                nb = convolve(m.astype(np.int32), np.ones((3, 3), np.int32), mode="constant") - m
                rr, cc = np.nonzero(m)
                rel = (
                    float(ckpt.density.relative(sample_vector(None, s)[None])[0])
                    if ckpt.density
                    else np.nan
                )
                rec["samples"].append(
                    {
                        "split": split,
                        "row": int(s["sample"]),
                        "env": s["env"],
                        "world": int(man["world"].iloc[int(s["sample"])]),
                        "time": float(man["time"].iloc[int(s["sample"])]),
                        "mask": m,
                        "rc": np.stack([rr, cc]).astype(np.int16),
                        "var": var[:, m].astype(np.float32),
                        "cvar": cvar[:, m].astype(np.float32),
                        "hvar": hv[:, m].astype(np.float32),
                        "hcvar": hc[:, m].astype(np.float32),
                        "labels": s["labels"].numpy()[:, m].astype(np.float32),
                        "truth": (
                            s["truth"][0].numpy()[m].astype(np.float32) if "truth" in s else None
                        ),
                        "mu": mu[m],
                        "sigma": sigma[m],
                        "components": s["components"].numpy()[:, m].astype(np.float32),
                        "features": s["features"].numpy()[:, m].astype(np.float32),
                        "neighbours": nb[m].astype(np.int8),
                        "relative": rel,
                    }
                )
        write_pickle(dest, rec)
        print(env, len(rec["samples"]), f"{time.time() - t0:.0f}s", flush=True)
