"""experiments/error_buckets.py and experiments/atom_snap.py agree with the run's own test."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from experiments import atom_snap, error_buckets
from riskcvar.evaluate import pooled
from riskcvar.job import run
from tests.conftest import tiny_train_config


@pytest.fixture(scope="module")
def tiny_run(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("lowalpha")
    run(tiny_train_config(tiny_dataset, out, "run_name=la", "trainer.max_epochs=1",
                          "logger=none"))  # fmt: skip
    table = pd.read_parquet(out / "metrics.parquet")
    return out / "checkpoints" / "last.ckpt", pooled(table[table.split == "worlds"],
                                                      ["method", "alpha"])  # fmt: skip


def test_the_buckets_add_up_to_the_runs_pooled_errors(tiny_run, tiny_dataset):
    ckpt, p = tiny_run
    sums = error_buckets.bucket_errors(str(ckpt), str(tiny_dataset), 0.1,
                                                      "test_worlds")  # fmt: skip
    total = sum(sums.values())
    assert total[0] > 0
    p = p.set_index(["method", "alpha"])
    np.testing.assert_allclose(total[1] / total[0], p.loc[("handcrafted", 0.1), "var_oracle_mae"],
                               rtol=1e-5)  # fmt: skip
    np.testing.assert_allclose(total[2] / total[0], p.loc[("model", 0.1), "var_oracle_mae"],
                               rtol=1e-5)  # fmt: skip
    np.testing.assert_allclose(total[4] / total[0], p.loc[("model", 0.1), "cvar_oracle_mae"],
                               rtol=1e-5)  # fmt: skip
    buckets = error_buckets.bucket_errors
    split = buckets(str(ckpt), str(tiny_dataset), 0.1, "test_worlds", by_component=True)
    assert len(split) == 6 and any(k.endswith("lethal by collision") for k in split)
    np.testing.assert_allclose(sum(split.values()), total, rtol=1e-9)  # a split, nothing lost


def test_the_snap_table_at_the_models_snap_is_the_runs_test(tiny_run, tiny_dataset):
    ckpt, p = tiny_run
    rows = atom_snap.snap_table(str(ckpt), str(tiny_dataset), "test_worlds")
    _, implied, var_err, _ = next(r for r in rows if r[0] == 0.06)  # the model's own snap
    m = p[p.method == "model"].set_index("alpha")
    np.testing.assert_allclose(var_err[0], m.loc[0.1, "var_oracle_mae"], rtol=1e-5)
    # ties within the tolerance may flip with float noise of another batch of alphas
    np.testing.assert_allclose(implied[4], m.loc[0.5, "implied_alpha_rand"], atol=1e-4)
