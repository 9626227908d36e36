"""The fuzz run of issue 15 (slow): >= 1,000 generated inputs, each in its own process with a
60 s timeout, counted per outcome; the acceptance bar is 0 crashes, hangs, tracebacks,
out-of-range outputs and accepted files whose points differ from the file's content. The
processes are forked from servers that imported riskcvar once (``tests/helpers/forkrun.py``):
a fresh interpreter per input spent most of the run on its imports.

* Reader inputs (``tests/helpers/malformed.py``, every class):
  ``python -m tests.helpers.malformed FILE OUT``
  reads a file as ``riskcvar-costmap`` does (read, NaN dropped, physical bounds) under the
  commands' error contract and stores the points, which are compared with the file's.
* Pipeline inputs: ``riskcvar-costmap`` end to end on generated clouds (valid, partly out of
  bounds, malformed), with the tiny test model, a copy with random bytes overwritten, one with
  NaN weights, and an ONNX export with another model's metadata; every file it writes is
  checked (VaR / CVaR / mu / sigma finite and in [0, 1] on known cells).
* The API path: every reader and pipeline input again, through the public Python API a library
  caller uses, no command's error contract around it (``python -m tests.helpers.malformed
  --api FILE OUT [MODEL]``: ``read_points`` -> ``to_robot_frame`` -> ``build_map`` -> the
  handcrafted ``costmap`` -> ``handcrafted_var_cvar``, and a pipeline input's model's
  ``var_cvar``). It must refuse with one of riskcvar's typed errors (``InputError`` and the
  others; a bare ``ValueError``, ``IndexError``, ``OSError``... is ``untyped-error``) or give
  finite outputs in [0, 1] on known cells, of the points the file holds.

``FUZZ_INPUTS`` (default 1000) and ``FUZZ_PIPELINE`` (default 60) set the counts; the counts
per outcome, per path (``command``: the reader helper and ``riskcvar-costmap``; ``api``) and in
all, are printed (``pytest -s``) and written to ``FUZZ_REPORT`` when set.
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import queue
import re
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.helpers.forkrun import ForkServer
from tests.helpers.malformed import (
    API_MAPS,
    API_UNTYPED,
    CLASSES,
    OUTCOMES,
    Case,
    judge_accepted,
    judge_error,
    random_case,
)

REPO = Path(__file__).resolve().parents[1]
TIMEOUT = 60
BAD = ("wrong-points", "traceback", "crash-signal", "hang", "out-of-range", "bug-exit",
       "untyped-error")  # fmt: skip


#: What the children need, imported once by each fork server (not onnxruntime: importing it
#: starts a thread, and a fork copies only the calling one).
PRELOAD = ("tests.helpers.malformed", "riskcvar.commands.costmap", "riskcvar.deploy.predictor",
           "riskcvar.cost", "riskcvar.risk", "riskcvar.mapping")  # fmt: skip
_SERVERS: queue.Queue[ForkServer] = queue.Queue()


@contextlib.contextmanager
def fork_servers(n: int) -> Iterator[None]:
    """``n`` fork servers for ``_run``, one per worker thread, closed at the end."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    servers = [ForkServer(PRELOAD, env=env, cwd=REPO) for _ in range(n)]
    for server in servers:
        _SERVERS.put(server)
    try:
        yield
    finally:
        for server in servers:
            server.close()
        while not _SERVERS.empty():
            _SERVERS.get_nowait()


def _run(module: str, argv: list[str], stderr: Path) -> tuple[int | None, str]:
    """``python -m module argv`` in a process of its own: (exit code, None after the timeout;
    its stderr)."""
    server = _SERVERS.get()
    try:
        rc = server.run(module, argv, stderr, TIMEOUT)
    finally:
        _SERVERS.put(server)
    return rc, stderr.read_text(errors="replace") if stderr.exists() else ""


def _failure(rc: int | None, err: str) -> str | None:
    """The outcome of a run that did not exit 0 or 2 cleanly, None when it did."""
    if rc is None:
        return "hang"
    if rc < 0:
        return "crash-signal"
    if "Traceback (most recent call last)" in err:
        return "traceback"
    if rc not in (0, 2):
        return "bug-exit"
    return None


def reader_outcome(case: Case, folder: Path, i: int) -> tuple[str, str]:
    path = case.write(folder, f"r{i:05d}_{case.name}")
    out = folder / f"r{i:05d}.out.npz"
    rc, err = _run("tests.helpers.malformed", [str(path), str(out)], folder / f"r{i:05d}.err")
    failed = _failure(rc, err)
    if failed:
        return failed, err[-300:]
    if rc == 2:
        line = err.strip().splitlines()[-1]
        outcome = judge_error(case)
        return outcome, line if outcome == "rejected-valid" or str(path) not in line else ""
    z = np.load(out)
    xyz = z["xyz"]
    if not np.isfinite(xyz).all() or (np.abs(xyz) > 1000).any():
        return "out-of-range", ""
    outcome = judge_accepted(case, xyz, z.get("intensity"))
    return outcome, case.name if outcome != "ok-correct" else ""


def _models(checkpoint: Path, folder: Path, rng: np.random.Generator) -> list[tuple[str, Path]]:
    """The tiny model, byte-corrupted copies, NaN weights, and a foreign ONNX file."""
    import onnx

    from riskcvar.deploy.onnx_file import export_checkpoint
    from riskcvar.models.checksum import checkpoint_sha256
    from riskcvar.models.metadata import CKPT_CHECKSUM

    models = [("good", checkpoint)]
    raw = checkpoint.read_bytes()
    for k in range(6):
        data = bytearray(raw)
        for where in rng.integers(0, len(data), int(rng.integers(1, 4))):
            data[where] ^= 1 << int(rng.integers(8))
        path = folder / f"flipped{k}.ckpt"
        path.write_bytes(bytes(data))
        models.append(("flipped", path))
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    name = next(k for k, v in ckpt["state_dict"].items() if v.is_floating_point())
    ckpt["state_dict"][name].view(-1)[0] = float("nan")
    ckpt[CKPT_CHECKSUM] = checkpoint_sha256(ckpt)
    torch.save(ckpt, folder / "nan.ckpt")
    models.append(("nan", folder / "nan.ckpt"))
    good, _ = export_checkpoint(checkpoint, folder / "good.onnx", check=False)
    props = {p.key: p.value for p in onnx.load(str(good)).metadata_props}
    ckpt["state_dict"][name].view(-1)[0] = 40.0
    ckpt[CKPT_CHECKSUM] = checkpoint_sha256(ckpt)
    torch.save(ckpt, folder / "other.ckpt")
    foreign, _ = export_checkpoint(folder / "other.ckpt", folder / "foreign.onnx", check=False)
    model = onnx.load(str(foreign))
    onnx.helper.set_model_props(model, props)
    onnx.save(model, str(foreign))
    models += [("onnx", good), ("foreign-onnx", foreign)]
    return models


def pipeline_outcome(case: Case, model: tuple[str, Path], folder: Path, i: int) -> tuple[str, str]:
    kind, path = model
    cloud = case.write(folder, f"p{i:05d}_{case.name}")
    out = folder / f"p{i:05d}_map"
    argv = [str(cloud), "--model", str(path), "-o", str(out), "--no-png", "-q"]
    rc, err = _run("riskcvar.commands.costmap", argv, folder / f"p{i:05d}.err")
    failed = _failure(rc, err)
    if failed:
        return failed, err[-300:]
    written = out.with_suffix(".npz")
    if rc == 2:
        if written.exists():
            return "out-of-range", "a file was written although the command failed"
        valid_input = case.error is None and kind in ("good", "onnx")
        return ("rejected-valid" if valid_input and "no known" not in err else "clean-error"), (
            err.strip()[-200:] if valid_input else ""
        )
    z = np.load(written)
    known = z["known"]
    for name in ("var", "cvar", "mu", "sigma", "handcrafted_var", "handcrafted_cvar"):
        on = z[name][known]
        if not np.isfinite(on).all() or (on < 0).any() or (on > 1).any():
            return "out-of-range", f"{name} of {case.name} with {kind}"
    if case.error is not None or kind in ("flipped", "nan", "foreign-onnx"):
        # accepted: a flipped byte may hit the zip's slack; the weights then still verify
        return ("ok-correct" if kind == "flipped" else "wrong-points"), f"{case.name} {kind}"
    return "ok-correct", ""


def api_outcome(
    case: Case, folder: Path, i: int, model: tuple[str, Path] | None = None
) -> tuple[str, str]:
    """The API path's outcome of a case (module docstring); with ``model`` its VaR / CVaR too."""
    kind = None if model is None else model[0]
    path = case.write(folder, f"a{i:05d}_{case.name}")
    out = folder / f"a{i:05d}.api.npz"
    argv = ["--api", str(path), str(out), *([] if model is None else [str(model[1])])]
    rc, err = _run("tests.helpers.malformed", argv, folder / f"a{i:05d}.err")
    if rc == API_UNTYPED:
        return "untyped-error", f"{case.name} {kind or ''}: {err.strip().splitlines()[-1][:300]}"
    failed = _failure(rc, err)
    if failed:
        return failed, err[-300:]
    valid_input = case.error is None and kind in (None, "good", "onnx")
    if rc == 2:
        line = err.strip().splitlines()[-1]
        return (
            ("rejected-valid", f"{case.name} {kind or ''}: {line[:300]}")
            if valid_input
            else ("clean-error", "")
        )
    z = np.load(out)
    known = z["known"]
    for name in API_MAPS:
        if name in z:
            on = z[name][known]
            if not np.isfinite(on).all() or (on < 0).any() or (on > 1).any():
                return "out-of-range", f"{name} of {case.name} with {kind}"
    if kind in ("nan", "foreign-onnx") and known.any():
        return "wrong-points", f"{case.name} {kind}"  # accepted a broken model's maps
    outcome = judge_accepted(case, z["xyz"], z.get("intensity"))
    return outcome, "" if outcome == "ok-correct" else f"{case.name} {kind or ''}"


def fuzz(checkpoint: Path, folder: Path, n_inputs: int, n_pipeline: int, seed: int = 0):
    """Counts per outcome and the details of every non-correct one."""
    rng = np.random.default_rng(seed)
    names = sorted(CLASSES)
    reader_cases = [CLASSES[names[i % len(names)]](rng) for i in range(n_inputs)]
    models = _models(checkpoint, folder, rng)
    jobs = [("command", reader_outcome, (c, folder, i)) for i, c in enumerate(reader_cases)]
    jobs += [("api", api_outcome, (c, folder, i)) for i, c in enumerate(reader_cases)]
    for i in range(n_pipeline):
        case = random_case(rng) if i % 3 else CLASSES["npz_out_of_bounds"](rng)
        model = models[i % len(models)]
        jobs.append(("command", pipeline_outcome, (case, model, folder, i)))
        jobs.append(("api", api_outcome, (case, folder, n_inputs + i, model)))
    with fork_servers(2), ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda job: (job[0], *job[1](*job[2])), jobs))
    counts = {
        p: collections.Counter(o for q, o, _ in results if q == p) for p in ("command", "api")
    }
    details = [(o, f"{p}: {d}") for p, o, d in results if d]
    return counts, details, len(reader_cases), n_pipeline


@pytest.mark.slow
def test_fuzz_run(checkpoint, tmp_path):
    n_inputs = int(os.environ.get("FUZZ_INPUTS", 1000))
    n_pipeline = int(os.environ.get("FUZZ_PIPELINE", 60))
    paths, details, n_read, n_pipe = fuzz(checkpoint, tmp_path, n_inputs, n_pipeline)
    counts = paths["command"] + paths["api"]
    names = (*OUTCOMES, "bug-exit", "untyped-error")
    report = {"inputs": n_read + n_pipe, "reader_inputs": n_read, "pipeline_inputs": n_pipe,
              "counts": {o: counts.get(o, 0) for o in names},
              "paths": {p: {o: c.get(o, 0) for o in names} for p, c in paths.items()},
              "details": details[:50]}  # fmt: skip
    print(json.dumps(report, indent=1))
    if os.environ.get("FUZZ_REPORT"):
        Path(os.environ["FUZZ_REPORT"]).write_text(json.dumps(report, indent=1))
    assert n_read + n_pipe >= 1000 or n_inputs < 1000
    bad = {o: counts[o] for o in BAD if counts.get(o)}
    assert not bad, (bad, [d for d in details if re.match("|".join(BAD), d[0])][:10])
    assert not counts.get("rejected-valid"), [d for d in details if d[0] == "rejected-valid"]
