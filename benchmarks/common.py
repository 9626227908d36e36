"""What the benchmarks share: the checkout's real KITTI scans, a model config by name, timing
stages round-robin, and the line that says which machine and load a figure came from."""

from __future__ import annotations

import contextlib
import io
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import torch
from tqdm import tqdm

from riskcvar.conf_schemas import CONF_DIR, compose_yaml
from riskcvar.config import to_dataclass
from riskcvar.io.files import atomic_write_text
from riskcvar.models import ModelConfig

#: The checkout's root, and its two real KITTI scans (tests/fixtures/kitti/SOURCE.md).
ROOT = Path(__file__).resolve().parents[1]
KITTI_SCANS = sorted((ROOT / "tests" / "fixtures" / "kitti").glob("*.bin"))
#: One timed call.
Stage = Callable[[], object]
T = TypeVar("T")


def printed_table(path: Path, command: str, work: Callable[[], T]) -> T:
    """Run ``work``, print what it prints, and write the same text as a docs table at ``path``
    (``riskcvar-report --docs`` fills the docs' blocks from such files), headed by the
    ``command`` that made it."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        result = work()
    text = buf.getvalue().strip()
    print(text)
    atomic_write_text(path, f"`{command}`:\n\n```\n{text}\n```\n")
    return result


def model_config(name: str) -> ModelConfig:
    """A model config YAML (a path ending in ``.yaml``, or conf/model/<name>.yaml when
    present), else the defaults of backbone ``name``."""
    path = Path(name) if name.endswith(".yaml") else CONF_DIR / "model" / f"{name}.yaml"
    if path.is_file() or name.endswith(".yaml"):  # a missing YAML path: compose_yaml says so
        return to_dataclass(ModelConfig, compose_yaml(path))
    return ModelConfig(backbone=name)


def time_round_robin(timed: dict[str, Stage], repeats: int, block: int = 5) -> dict[str, list]:
    """Milliseconds per call: rounds of ``block`` timed calls of each stage in turn, each block
    after one untimed call (so one stage's idle threads, caches and allocations do not land in
    the next one's figures), until every stage has ``repeats`` calls."""
    times: dict[str, list] = {k: [] for k in timed}
    rounds = -(-repeats // block)
    for _ in tqdm(range(rounds), desc="timing rounds", leave=False):
        for name, fn in timed.items():
            fn()
            for _ in range(block):
                t = time.perf_counter()
                fn()
                times[name].append((time.perf_counter() - t) * 1e3)
    return times


def machine_line() -> str:
    """The processor, the cores this process may use, the load average and torch's threads."""
    return (f"machine: {platform.processor() or platform.machine()}, "
            f"{len(os.sched_getaffinity(0))} cores (load average {os.getloadavg()[0]:.1f}), "
            f"torch {torch.__version__}, {torch.get_num_threads()} threads")  # fmt: skip
