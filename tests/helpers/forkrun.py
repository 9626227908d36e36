"""A fork server for the fuzz run: every input still runs in a process of its own, as
``python -m MODULE ARGS`` would, but forked from a server that imported riskcvar once.

A fresh interpreter pays 1-5 s of imports (numpy, scipy, torch, onnxruntime) before it reads the
first byte; the fuzz's 2,000-odd inputs spent most of their time there. A forked child starts
with those modules loaded and nothing else shared: a crash (a signal), a hang (killed after the
timeout), a traceback or an exit code are its own, as in a subprocess.

Protocol (``python -m tests.helpers.forkrun MODULE...`` preloads the modules, then): one JSON job
per line on stdin, ``{"module": M, "argv": [...], "stderr": PATH, "timeout": S}``; one JSON line
back per job, ``{"rc": exit code, negative for a signal, null for a timeout}``. The child's
stderr goes to PATH, its stdout and stdin to /dev/null. ``ForkServer`` is the client.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import runpy
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _child(job: dict) -> None:
    """Run the job's module as ``__main__`` with its argv, then exit with its code (never
    returns). Its stdio are re-opened first, so nothing reaches the server's protocol pipe."""
    code = 1
    try:
        err = os.open(job["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        null = os.open(os.devnull, os.O_RDWR)
        os.dup2(null, 0)
        os.dup2(null, 1)
        os.dup2(err, 2)
        sys.argv = [job["module"], *job["argv"]]
        try:
            runpy.run_module(job["module"], run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as exit_:
            if exit_.code is None or isinstance(exit_.code, int):
                code = exit_.code or 0
            else:  # as the interpreter does: the message on stderr, status 1
                print(exit_.code, file=sys.stderr)
        except BaseException:
            traceback.print_exc()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
    finally:
        os._exit(code)


def _wait(pid: int, timeout: float) -> int | None:
    """The child's exit code (negative: the signal that ended it), None when it ran past
    ``timeout`` and was killed."""
    deadline, pause = time.monotonic() + timeout, 0.001
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status)
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return None
        time.sleep(pause)
        pause = min(2 * pause, 0.02)


def serve(preload: Sequence[str]) -> None:
    """Import ``preload``, then fork one child per job line on stdin (module docstring)."""
    for name in preload:
        importlib.import_module(name)
    tasks = Path("/proc/self/task")
    if tasks.is_dir() and len(list(tasks.iterdir())) > 1:  # a fork copies the calling thread only
        raise SystemExit(f"forkrun: importing {', '.join(preload)} started a thread; preload "
                         "less (onnxruntime starts one)")  # fmt: skip
    protocol = sys.stdout
    for line in sys.stdin:
        job = json.loads(line)
        pid = os.fork()
        if pid == 0:
            _child(job)
        rc = _wait(pid, float(job["timeout"]))
        protocol.write(json.dumps({"rc": rc}) + "\n")
        protocol.flush()


class ForkServer:
    """A server process (``serve``) that preloads ``preload``; ``run`` is thread-safe, one job
    at a time (start one server per worker thread for parallel jobs). ``env`` and ``cwd`` are
    the server's, hence every child's; the repository is put first on its ``PYTHONPATH``."""

    def __init__(
        self, preload: Sequence[str], env: dict[str, str] | None = None, cwd: Path | None = None
    ) -> None:
        env = dict(os.environ if env is None else env)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "tests.helpers.forkrun", *preload],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=cwd,
        )  # fmt: skip
        self._lock = threading.Lock()

    def run(self, module: str, argv: Sequence[str], stderr: Path, timeout: float) -> int | None:
        """``python -m module argv``'s exit code in a forked child (None: killed after
        ``timeout`` s; negative: ended by that signal); its stderr is written to ``stderr``."""
        job = {"module": module, "argv": [str(a) for a in argv], "stderr": str(stderr),
               "timeout": timeout}  # fmt: skip
        with self._lock:
            assert self._proc.stdin is not None and self._proc.stdout is not None
            self._proc.stdin.write(json.dumps(job) + "\n")
            self._proc.stdin.flush()
            line = self._proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the fork server died (exit {self._proc.poll()})")
        return json.loads(line)["rc"]

    def close(self) -> None:
        if self._proc.stdin is not None:
            self._proc.stdin.close()
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()

    def __enter__(self) -> ForkServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


if __name__ == "__main__":
    serve(sys.argv[1:])
