"""Training-side levers of the held-out study (docs/held-out.md): change only the training
families' data, keep every held-out environment's samples as ``data/small`` has them, and run
``make sweep``'s holdouts on it.

Two levers, one change each against ``data/small`` (40 samples per world, seed 0):

* ``worlds``: more worlds per family, the same samples per environment
  (``data.samples_per_world=10``: 2.5-5x the worlds);
* ``relief``: the natural-terrain families' ground relief (LM, LC, TA, TB: every component of
  the first ``fractal_noise`` their generators draw, the ground's; not the ceiling's, nor the
  section's shape) scaled per world by a factor drawn from U(0.1, 1.0), seeded by the family
  and the world seed apart from the generator's own stream, so some mines, caves and tubes have
  floors as clean as SA's at range. SA and SO are unchanged.

Steps (the held-out environment's samples, and SA's and SO's for ``relief``, come from
``--base``, so each run's ``ood`` split is the baseline's samples, byte for byte)::

    python -m experiments.training_levers generate relief outputs/levers/relief_data
    python -m experiments.training_levers prepare outputs/levers/relief_data outputs/levers/relief
    python -m experiments.training_levers sweep outputs/levers/relief [--holdouts SA]
    python -m experiments.training_levers table base=logs/sweeps/ood relief=outputs/levers/relief

``prepare`` writes one data root per holdout (``data_<ENV>``: symlinks to the samples, the
manifest and journal rows of each environment from its source, the manifest in the store's
order: the splits follow the row order, so a lever's runs split as the baseline's); ``sweep`` trains
``experiment=sweep_ood`` on each, two at a time with one torch thread each, as ``make sweep``
does; ``table`` writes ``OUT/tables/training-levers.md`` (the docs' block of that name) and
``OUT/training_levers.parquet``: ``riskcvar.report.ood``'s table of the model alone.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from riskcvar.sim.environments import ENVIRONMENTS as FAMILIES

ENVIRONMENTS = tuple(FAMILIES)
#: The families whose ground relief ``relief`` scales, and the range of the factor.
NATURAL = ("LM", "LC", "TA", "TB")
RELIEF = (0.1, 1.0)
WORLDS_PER = 10  # ``worlds``: samples per world
BASE = Path("data/small")
RUN = "pconv_unet_lite_res_components_cvar_mean_holdout-{env}"


def relief_factor(env: str, seed: int) -> float:
    """The world's relief factor, from its own stream (the generator's stays as it was)."""
    return float(np.random.default_rng([sum(map(ord, env)), int(seed)]).uniform(*RELIEF))


@contextlib.contextmanager
def relief_scaled() -> Iterator[None]:
    """The natural families' ground relief scaled per world (module docstring) inside the
    block, in this process and the generation workers it forks; restored after it."""
    import riskcvar.sim.environments as envs
    import riskcvar.sim.environments.cave as cave
    import riskcvar.sim.environments.lavatube as lava
    import riskcvar.sim.environments.mine as mine

    state = {"calls": 0, "factor": 1.0}
    modules = {m: m.fractal_noise for m in (cave, lava, mine)}
    builders = dict(envs.ENVIRONMENTS)

    def scaled(noise: Callable) -> Callable:
        def fractal_noise(raster, rng, components):
            state["calls"] += 1
            k = state["factor"] if state["calls"] == 1 else 1.0  # the first draw: the ground
            return noise(raster, rng, [(w, a * k) for w, a in components])

        return fractal_noise

    def world(env: str, build: Callable) -> Callable:
        def make(seed: int):
            state["calls"], state["factor"] = 0, relief_factor(env, seed)
            return build(seed)

        return make

    for module, noise in modules.items():
        module.fractal_noise = scaled(noise)
    for env in NATURAL:
        name, build = builders[env]
        envs.ENVIRONMENTS[env] = (name, world(env, build))
    try:
        yield
    finally:
        for module, noise in modules.items():
            module.fractal_noise = noise
        envs.ENVIRONMENTS.update(builders)


def generate(lever: str, out: Path) -> int:
    """``riskcvar-generate`` of the lever's data into ``out``: for ``relief`` the natural
    families only (SA and SO at 0 samples: ``prepare`` takes them from the base), for
    ``worlds`` every environment; ``lever.json`` says which."""
    from riskcvar.commands.generate import main as generate_main
    from riskcvar.io.files import atomic_write_text

    if lever == "relief":
        argv = [f"data.environments.{e}=0" for e in ENVIRONMENTS if e not in NATURAL]
    else:
        argv = [f"data.samples_per_world={WORLDS_PER}"]
    sys.argv = ["riskcvar-generate", f"data.root={out}", *argv]
    with relief_scaled() if lever == "relief" else contextlib.nullcontext():
        try:
            generate_main()
        except SystemExit as done:
            if done.code:
                return int(done.code)
    atomic_write_text(out / "lever.json", json.dumps({"lever": lever}) + "\n")
    return 0


def prepare(data: Path, out: Path, base: Path = BASE) -> list[Path]:
    """One data root per holdout under ``out``: the held-out environment from ``base``, and
    for ``relief`` SA and SO too (the lever leaves them as they are); the rest from ``data``."""
    from omegaconf import OmegaConf

    from riskcvar.data.store import write_manifest
    from riskcvar.io.files import atomic_write_text

    lever = json.loads((data / "lever.json").read_text())["lever"]
    kept = set(ENVIRONMENTS) - set(NATURAL) if lever == "relief" else set()
    roots = []
    for hold in ENVIRONMENTS:
        root = out / f"data_{hold}"
        if root.exists():
            shutil.rmtree(root)
        (root / "samples").mkdir(parents=True)
        src = {e: base if e in kept | {hold} else data for e in ENVIRONMENTS}
        for e in ENVIRONMENTS:
            os.symlink((src[e] / "samples" / e).resolve(), root / "samples" / e)
        manifest = [pd.read_csv(src[e] / "manifest.csv").query("environment == @e")
                    for e in ENVIRONMENTS]  # fmt: skip
        # in the dataset's own order (environment, sample): the splits follow the row order
        rows = write_manifest(root, pd.concat(manifest).to_dict("records"))
        config = OmegaConf.load(data / "dataset.yaml")  # its samples per environment: the root's
        traverse = rows[~rows["heldout_world"].astype(bool)].groupby("environment").size()
        config.environments = {e: int(traverse.get(e, 0)) for e in ENVIRONMENTS}
        atomic_write_text(root / "dataset.yaml", OmegaConf.to_yaml(config))
        journal = [
            x
            for e in ENVIRONMENTS
            for x in (src[e] / "manifest.journal.jsonl").read_text().splitlines(keepends=True)
            if json.loads(x)["environment"] == e
        ]
        atomic_write_text(root / "manifest.journal.jsonl", "".join(journal))
        roots.append(root)
        print(hold, {e: "base" if src[e] == base else lever for e in ENVIRONMENTS})
    return roots


def sweep(out: Path, holdouts: list[str]) -> int:
    """``experiment=sweep_ood`` on each holdout's root, two at a time, one thread each."""
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    bin_ = Path(sys.executable).parent / "riskcvar-train"
    failed = 0
    for pair in (holdouts[i : i + 2] for i in range(0, len(holdouts), 2)):
        running = []
        for hold in pair:
            run = out / f"{ENVIRONMENTS.index(hold)}_{RUN.format(env=hold)}"
            argv = [str(bin_), "experiment=sweep_ood", f"data.holdout={hold}",
                    f"data.root={out / f'data_{hold}'}", "threads=1", f"hydra.run.dir={run}",
                    "trainer.enable_progress_bar=False",
                    "~callbacks.progress_bar=null"]  # fmt: skip
            log = open(out / f"train_{hold}.log", "w")  # noqa: SIM115 (closed below)
            proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env)
            running.append((proc, log))
        for proc, log in running:
            failed += proc.wait() != 0
            log.close()
    return 1 if failed else 0


def table(levers: dict[str, Path]) -> pd.DataFrame:
    """``riskcvar.report.ood.ood_table`` of the model alone (no fallback) for every lever's
    run folders, with a ``lever`` column."""
    from riskcvar.report.ood import ood_table

    out = []
    for name, folder in levers.items():
        frames = [pd.read_parquet(p).assign(run_dir=str(p.parent))
                  for p in sorted(Path(folder).rglob("metrics.parquet"))
                  if "report" not in p.relative_to(folder).parts]  # fmt: skip
        rows = pd.concat(frames, ignore_index=True)
        out.append(ood_table(rows[rows["method"] != "deployed"]).assign(lever=name))
    return pd.concat(out, ignore_index=True)


def markdown(t: pd.DataFrame) -> str:
    """One row per lever, one cell per held-out environment it ran: the pooled 5th percentile
    of (model - handcrafted) skill / the smallest 95th percentile over alpha (at that alpha) /
    the largest calibration error; the bars where all six ran."""
    from riskcvar.report.ood import ood_bars

    rows = []
    for lever, part in t.groupby("lever", sort=False):
        row: dict[str, str] = {"lever": lever}
        for env in ENVIRONMENTS:
            e = part[part["env"] == env]
            if e.empty:
                row[env] = "not run"
                continue
            per, over = e[e["alpha"].notna()], e[e["alpha"].isna()].iloc[0]
            worst = per.loc[per["hi_model"].idxmin()]
            row[env] = (f"{over['lo_model']:+.4f} / {worst['hi_model']:+.4f} "
                        f"({worst['alpha']:g}) / {over['calibration_model']:.3f}")  # fmt: skip
        full = part["env"].nunique() == len(ENVIRONMENTS)
        assert (part["deployed_is"] == "model").all()  # no fallback rows: the bars judge the model
        for name, bar in zip(("never worse", "better in most", "calibrated"),
                             ood_bars(part), strict=True):  # fmt: skip
            row[name] = ("PASS" if bar["passed"] else "FAIL") if full else "-"
        rows.append(row)
    return (
        "`python -m experiments.training_levers table`: the model alone (no fallback) on each "
        "holdout run's `ood` split; per held-out environment, the pooled 5th percentile of "
        "(model - handcrafted) joint skill / the smallest 95th percentile over alpha 0.1..0.9 "
        "(at that alpha) / the largest calibration error |randomized implied alpha - alpha|:"
        "\n\n" + pd.DataFrame(rows).to_markdown(index=False) + "\n"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="step", required=True)
    g = sub.add_parser("generate")
    g.add_argument("lever", choices=["relief", "worlds"])
    g.add_argument("out", type=Path)
    r = sub.add_parser("prepare")
    r.add_argument("data", type=Path)
    r.add_argument("out", type=Path)
    r.add_argument("--base", type=Path, default=BASE)
    s = sub.add_parser("sweep")
    s.add_argument("out", type=Path)
    s.add_argument("--holdouts", nargs="+", default=list(ENVIRONMENTS), choices=ENVIRONMENTS)
    t = sub.add_parser("table")
    t.add_argument("levers", nargs="+", metavar="NAME=FOLDER", help="a lever and its runs")
    t.add_argument("--out", type=Path, default=Path("outputs/levers"))
    args = p.parse_args(argv)
    if args.step == "generate":
        return generate(args.lever, args.out)
    if args.step == "prepare":
        prepare(args.data, args.out, args.base)
        return 0
    if args.step == "sweep":
        return sweep(args.out, args.holdouts)
    from riskcvar.io.files import atomic_path, atomic_write_text

    if any("=" not in item for item in args.levers):
        p.error("table: give each lever as NAME=FOLDER")
    levers = dict(item.split("=", 1) for item in args.levers)
    t = table({name: Path(folder) for name, folder in levers.items()})
    with atomic_path(args.out / "training_levers.parquet") as tmp:
        t.to_parquet(tmp)
    text = markdown(t)
    atomic_write_text(args.out / "tables" / "training-levers.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
