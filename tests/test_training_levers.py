"""experiments/training_levers (the training-side lever rows of docs/held-out.md): the relief
lever scales the natural families' ground only, per world, and is undone after; ``prepare``
takes the held-out environment (and SA, SO for relief) from the base data."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf

from experiments import training_levers as levers
from riskcvar.data.store import COLUMNS
from riskcvar.sim.environments import make_world


def test_relief_scales_the_ground_of_natural_families_only():
    before = {e: make_world(e, 3) for e in ("LM", "SA")}
    with levers.relief_scaled():
        lm, sa = make_world("LM", 3), make_world("SA", 3)
    k = levers.relief_factor("LM", 3)
    assert levers.RELIEF[0] <= k <= levers.RELIEF[1] and k != levers.relief_factor("LM", 4)
    open_ = np.abs(before["LM"].ground) < 5  # the rock outside the mine is not relief
    relief = before["LM"].ground - np.median(before["LM"].ground[open_])
    assert 0 < np.std((lm.ground - before["LM"].ground)[open_]) < np.std(relief[open_])
    np.testing.assert_array_equal(sa.ground, before["SA"].ground)
    np.testing.assert_array_equal(make_world("LM", 3).ground, before["LM"].ground)  # undone


def fake_data(root, tag, worlds):
    """A data root with one sample file per environment (its content: ``tag``)."""
    rows = []
    for env in levers.ENVIRONMENTS:
        (root / "samples" / env).mkdir(parents=True)
        rel = f"samples/{env}/{env}_{tag}.npz"
        (root / rel).write_text(tag)
        row = dict.fromkeys(COLUMNS, 0)
        rows.append(
            {
                **row,
                "environment": env,
                "sample": 0,
                "file": rel,
                "world": worlds,
                "heldout_world": False,
            }
        )
    pd.DataFrame(rows).to_csv(root / "manifest.csv", index=False)
    (root / "manifest.journal.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (root / "dataset.yaml").write_text(f"name: {tag}\nenvironments: {{SA: 0}}\n")
    return root


@pytest.mark.parametrize("lever", ["relief", "worlds"])
def test_prepare_takes_the_held_out_environment_from_the_base(tmp_path, lever):
    base = fake_data(tmp_path / "base", "base", 2)
    data = fake_data(tmp_path / "lever", "lever", 8)
    (data / "lever.json").write_text(json.dumps({"lever": lever}))
    roots = levers.prepare(data, tmp_path / "out", base)
    assert [r.name for r in roots] == [f"data_{e}" for e in levers.ENVIRONMENTS]
    for hold, root in zip(levers.ENVIRONMENTS, roots, strict=True):
        manifest = pd.read_csv(root / "manifest.csv")
        for _, row in manifest.iterrows():
            env = row["environment"]
            from_base = env == hold or (lever == "relief" and env not in levers.NATURAL)
            want = "base" if from_base else "lever"
            assert (root / row["file"]).read_text() == want, (hold, env)
        journal = [
            json.loads(x) for x in (root / "manifest.journal.jsonl").read_text().split("\n") if x
        ]
        assert sorted(r["file"] for r in journal) == sorted(manifest["file"])
        assert list(manifest["environment"]) == sorted(levers.ENVIRONMENTS)  # the store's order
        config = OmegaConf.load(root / "dataset.yaml")
        assert config.name == "lever" and dict(config.environments) == dict.fromkeys(
            levers.ENVIRONMENTS, 1
        )
