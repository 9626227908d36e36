"""The package as a user installs it: a (non-editable) wheel built from the tree, in a fresh
virtual environment, used from a directory outside the source tree -- the top-level ``conf/``
is mapped into it (``setup.py``), so the console scripts and a one-epoch ``data=tiny`` training
run find the Hydra configs inside the package; and the checkout itself reads ``conf/``."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _run(args: list[str], cwd: Path, **kw) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # no source tree on the path
    done = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, **kw)
    assert done.returncode == 0, f"{args}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def venv(tmp_path_factory) -> Path:
    """A fresh venv holding the riskcvar wheel; its dependencies come from this interpreter's
    site-packages through a .pth file (no network: the wheel itself is installed, not linked)."""
    tmp = tmp_path_factory.mktemp("install")
    wheels = tmp / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
          "-w", str(wheels), str(REPO)], cwd=tmp)  # fmt: skip
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp)
    py = venv / "bin" / "python"
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                     cwd=tmp).stdout.strip())  # fmt: skip
    (site / "deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    wheel = next(wheels.glob("riskcvar-*.whl"))
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
          str(wheel)], cwd=tmp)  # fmt: skip
    return venv


@pytest.mark.slow
def test_the_wheel_installs_the_package_its_configs_and_model(venv, tmp_path):
    out = _run([str(venv / "bin" / "python"), "-c",
                "import riskcvar, riskcvar.config as c, riskcvar.shipped as s; "
                "print(riskcvar.__file__); print((c.CONF_DIR / 'train.yaml').is_file()); "
                "print(s.default_model().is_file())"], cwd=tmp_path).stdout  # fmt: skip
    path, has_conf, has_model = out.split()
    assert Path(path).is_relative_to(venv) and has_conf == "True" and has_model == "True"


def test_the_checkout_reads_the_top_level_conf():
    from riskcvar.config import CONF_DIR

    assert CONF_DIR == REPO / "conf"
    assert (CONF_DIR / "train.yaml").is_file()
    assert (CONF_DIR / "model" / "pconv_unet.yaml").is_file()


#: every console script of pyproject.toml
COMMANDS = [
    *("riskcvar-train", "riskcvar-eval", "riskcvar-generate", "riskcvar-report", "riskcvar-plan"),
    *("riskcvar-study", "riskcvar-calibrate", "riskcvar-fallback", "riskcvar-costmap"),
    *("riskcvar-stream", "riskcvar-export", "riskcvar-import-bag"),
]


def test_every_console_script_is_a_commands_main():
    import tomllib

    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert sorted(scripts) == sorted(COMMANDS)
    for name, target in scripts.items():
        module = name.removeprefix("riskcvar-").replace("-", "_")
        assert target == f"riskcvar.commands.{module}:main", name


@pytest.mark.slow
@pytest.mark.parametrize("command", COMMANDS)
def test_console_scripts_run_outside_the_tree(venv, tmp_path, command):
    out = _run([str(venv / "bin" / command), "--help"], cwd=tmp_path).stdout
    assert "usage:" in out or "== Config ==" in out  # argparse's or Hydra's help


@pytest.mark.slow
def test_one_epoch_tiny_train_outside_the_tree(venv, tmp_path):
    _run([str(venv / "bin" / "riskcvar-train"), "data=tiny",
          f"data.root={tmp_path / 'tiny'}", "trainer.max_epochs=1", "logger=none",
          "trainer.enable_progress_bar=false", "~callbacks.progress_bar",
          f"hydra.run.dir={tmp_path / 'run'}"], cwd=tmp_path, timeout=900)  # fmt: skip
    assert (tmp_path / "tiny" / "dataset.yaml").is_file()
    assert (tmp_path / "run" / "checkpoints" / "last.ckpt").is_file()
    assert (tmp_path / "run" / "metrics.parquet").is_file()


@pytest.mark.parametrize("entry", ["riskcvar.commands.train", "riskcvar.commands.costmap"])
def test_a_fresh_command_process_sets_the_passive_openmp_wait_before_torch(entry):
    """``python -m riskcvar.commands.<name>`` (and so every console script) sets
    ``OMP_WAIT_POLICY=PASSIVE`` before torch loads its OpenMP runtime, which reads it once;
    a value the user set stays."""
    probe = (f"import sys, runpy, os; sys.argv = ['{entry}', '--help']; import riskcvar.commands; "
             "assert 'torch' not in sys.modules; print(os.environ['OMP_WAIT_POLICY'])")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "PASSIVE", out.stderr
    mine = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          env={**env, "OMP_WAIT_POLICY": "ACTIVE"})  # fmt: skip
    assert mine.stdout.strip() == "ACTIVE"
    done = subprocess.run([sys.executable, "-m", entry, "--help"], env=env, capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
