"""Time one dataset sample, stage by stage: ``data=paper`` (400 x 400 at 0.1 m, K = 8; target
<= 2 s on this machine) and ``data=small`` (160 x 160 at 0.25 m, K = 8).

    python -m benchmarks.sim [--repeats 3] [--envs SA LC TB]

Stages: raycast (the history of VLP-16 scans and camera frames, from the true poses),
realisations (K + 1 draws of noise, dropouts and drift, aggregated into robot-frame clouds),
mapping (``build_map``: segmentation, elevation, features, voxels), cost (handcrafted mu and
sigma of the input, mu of every draw, the truth), write (float16, compress, checksum, atomic
write). Building a world and its ray-casting scene happens once per world (not per sample)
and is reported apart. One process, one thread for the ray caster, as in a generation worker.
"""

from __future__ import annotations

import argparse
import tempfile
import time

from riskcvar.conf_schemas import compose_config
from riskcvar.data.generate import Task, WorldContext, build_sample, data_config
from riskcvar.data.sample import Timer
from riskcvar.data.store import write_sample
from riskcvar.data.writer import to_disk

STAGES = ("raycast", "realisations", "mapping", "cost", "write")


def bench(name: str, envs: list[str], repeats: int) -> dict[str, float]:
    cfg = data_config(compose_config("generate", [f"data={name}"]).data)
    totals = dict.fromkeys(STAGES, 0.0)
    build, n = 0.0, 0
    with tempfile.TemporaryDirectory() as tmp:
        for env in envs:
            t = time.perf_counter()
            ctx = WorldContext.build(cfg, env, 0)
            build_sample(cfg, ctx, Task(env, 0, 0, 0, 0))  # the first cast builds the BVH
            build += time.perf_counter() - t
            for r in range(repeats):
                task = Task(env, 0, 0, 5 + r, 5 + r)
                timer = Timer()
                arrays = build_sample(cfg, ctx, task, timer)
                t = time.perf_counter()
                write_sample(tmp, f"{env}_{r}.npz", to_disk(arrays))
                timer.add("write", t)
                for k in STAGES:
                    totals[k] += timer.seconds.get(k, 0.0)
                n += 1
    per = {k: v / n for k, v in totals.items()}
    per["total"] = sum(per.values())
    per["world_build"] = build / len(envs)
    grid = cfg.grid
    print(f"\ndata={name}: {grid.size} x {grid.size} at {grid.resolution} m, K = "
          f"{cfg.label_draws}, {n} samples over {', '.join(envs)}")  # fmt: skip
    print(f"{'stage':<14}{'s / sample':>12}{'share':>8}")
    for k in (*STAGES, "total"):
        share = per[k] / per["total"] if k != "total" else 1.0
        print(f"{k:<14}{per[k]:>12.3f}{share:>8.0%}")
    print(f"{'(world build)':<14}{per['world_build']:>12.3f}   once per world and worker")
    return per


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--envs", nargs="+", default=["SA", "SO", "LM", "LC", "TA", "TB"])
    args = ap.parse_args()
    paper = bench("paper", args.envs, args.repeats)
    small = bench("small", args.envs, args.repeats)
    print(f"\npaper sample: {paper['total']:.2f} s (target <= 2 s: "
          f"{'met' if paper['total'] <= 2.0 else 'NOT met'}); small sample: "
          f"{small['total']:.2f} s; ratio {paper['total'] / small['total']:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
