"""The fuzz run's fork server (``tests/helpers/forkrun.py``): each job's exit code, signal,
timeout and stderr are its own, as a subprocess's would be."""

from __future__ import annotations

import os
import textwrap

from tests.helpers.forkrun import ForkServer

JOBS = {
    "fr_ok": "import sys; print('out'); print('err', sys.argv[1:], file=sys.stderr)",
    "fr_exit2": "raise SystemExit(2)",
    "fr_message": "raise SystemExit('a message')",
    "fr_raise": "def f():\n    raise KeyError('boom')\nf()",
    "fr_segv": "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)",
    "fr_hang": "import time; time.sleep(60)",
    "fr_state": "import fr_shared; fr_shared.N.append(1); raise SystemExit(len(fr_shared.N))",
}


def test_fork_server_reports_what_a_subprocess_would(tmp_path):
    for name, code in JOBS.items():
        (tmp_path / f"{name}.py").write_text(textwrap.dedent(code) + "\n")
    (tmp_path / "fr_shared.py").write_text("N = []\n")
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    err = tmp_path / "stderr.txt"
    with ForkServer(["fr_shared"], env=env, cwd=tmp_path) as server:
        assert server.run("fr_ok", ["a", "b"], err, 10) == 0
        assert err.read_text() == "err ['a', 'b']\n"  # stdout is not on the protocol pipe
        assert server.run("fr_exit2", [], err, 10) == 2
        assert server.run("fr_message", [], err, 10) == 1
        assert err.read_text() == "a message\n"
        assert server.run("fr_raise", [], err, 10) == 1
        assert "Traceback (most recent call last)" in err.read_text()
        assert "KeyError: 'boom'" in err.read_text()
        assert server.run("fr_segv", [], err, 10) == -11
        assert server.run("fr_hang", [], err, 0.5) is None
        # a child's changes to preloaded modules die with it
        assert server.run("fr_state", [], err, 10) == 1
        assert server.run("fr_state", [], err, 10) == 1
        assert server.run("fr_ok", [], err, 10) == 0  # the server survived all of it
