"""experiments/heldout (the study behind docs/held-out.md) on a tiny synthetic cached sample:
the shrink family, the cell types, and the grid's scores at lam = 1 against the model's own."""

import numpy as np
import pytest

from experiments.heldout.__main__ import ORDER, STEPS, main
from experiments.heldout.common import ALPHAS, TYPES, cell_type
from experiments.heldout.grid import LAMS, sample_grid
from experiments.heldout.levers import full_alpha, shrink
from riskcvar.risk import fz_score


def sample(seed=0):
    """A cached sample as ``cache`` stores one: 3 label draws over 4 known cells."""
    rng = np.random.default_rng(seed)
    a, p = len(ALPHAS), 4
    hvar = np.sort(rng.uniform(0, 0.5, (a, p)), axis=0)
    var = np.clip(hvar + rng.normal(0, 0.05, (a, p)), 0, 1)
    labels = rng.uniform(0, 1, (3, p))
    labels[2, 1] = np.nan  # a draw that did not reach cell 1
    components = np.zeros((5, p))
    components[1, 2] = 0.3  # cell 2: step
    components[4, 3] = 0.5  # cell 3: collision
    return {
        "split": "test_ood", "env": "SO", "row": 0, "relative": 1.5,
        "var": var.astype(np.float32), "cvar": np.clip(var + 0.1, 0, 1).astype(np.float32),
        "hvar": hvar.astype(np.float32), "hcvar": (hvar + 0.2).astype(np.float32),
        "labels": labels.astype(np.float32), "components": components,
        "sigma": np.array([0.0, 0.1, 0.1, 0.1]), "mu": np.full(p, 0.2),
    }  # fmt: skip


def test_shrink_ends_at_the_two_maps_and_keeps_cvar_above_var():
    s = sample()
    v1, c1 = shrink(s, full_alpha(np.ones(9)))
    np.testing.assert_allclose(v1, s["var"], atol=1e-6)
    np.testing.assert_allclose(c1, s["cvar"], atol=1e-6)
    v0, c0 = shrink(s, full_alpha(np.zeros(9)))
    np.testing.assert_allclose(v0, s["hvar"])
    np.testing.assert_allclose(c0, s["hcvar"])
    v2, c2 = shrink(s, full_alpha(np.full(9, 2.0)))
    assert (v2 >= 0).all() and (v2 <= 1).all() and (c2 >= v2).all()


def test_cell_types():
    assert [TYPES[t] for t in cell_type(sample())] == ["sigma=0", "none", "step", "collision"]


def test_grid_at_lam_one_scores_the_model():
    s = sample()
    g = sample_grid(s, "SO")
    i = int(np.flatnonzero(np.isclose(LAMS, 1.0))[0])
    lab = s["labels"].astype(np.float64)
    known = np.isfinite(lab)
    v, c = s["var"].astype(np.float64), s["cvar"].astype(np.float64)
    r = np.where(known, lab, 0.0)[:, None]
    fz = np.where(known[:, None], fz_score(r, v[None], c[None], ALPHAS[None, :, None]), 0.0)
    np.testing.assert_allclose(g["fz"][i].sum(-1), fz.sum((0, 2)))
    np.testing.assert_array_equal(g["n"], [3, 2, 0, 3, 0, 0, 3])  # known draws per type


@pytest.mark.parametrize("step", [*STEPS, "all"])
def test_every_step_has_a_command(step, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([step, "--help"])
    assert exit_.value.code == 0
    assert "work" in capsys.readouterr().out
    assert set(ORDER) <= set(STEPS)
