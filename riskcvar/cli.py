"""One error contract for every command: a failure is one line on stderr, never a traceback.

``run_command(prog, work, inputs)`` runs ``work()`` and turns what it raises into one line,
``<prog>: error: <message>``, and a non-zero exit (``SystemExit``): 2 for failures that bad
input explains (``ValueError``: the project's file, config and checksum errors; ``OSError``:
missing files, permissions, a full disk; Hydra's and OmegaConf's config errors), 1 for anything
else (a bug: the line names the exception's type, ``RISKCVAR_TRACEBACK=1`` shows the
traceback), 130 for Ctrl-C. A message that names none of ``inputs`` is prefixed with the
first, so the user always sees which file it was about. ``check_output`` /
``check_output_dir`` check an output path before the work starts; ``configure_logging`` shows
the progress messages of ``LOGGERS`` on stderr.
"""

from __future__ import annotations

import errno
import logging
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from riskcvar.io.files import OutputError

#: Exit status of a failure that bad input explains, of an unexpected one, of Ctrl-C.
EXIT_INPUT, EXIT_BUG, EXIT_INTERRUPT = 2, 1, 130
TRACEBACK_ENV = "RISKCVAR_TRACEBACK"
#: The loggers a command shows: the deployment's, the readers' and the dataset writers'.
LOGGERS = ("riskcvar.deploy", "riskcvar.io", "riskcvar.data")


def one_line(err: BaseException, inputs: Sequence[str | Path] = ()) -> str:
    """The message of ``err`` on one line, prefixed with ``inputs[0]`` if it names none (an
    ``OutputError`` names the file it could not write, not an input)."""
    text = " ".join(str(err).split()) or type(err).__name__
    if isinstance(err, OSError) and err.filename is not None and str(err.filename) not in text:
        text = f"{err.filename}: {text}"
    names = [str(p) for p in inputs if p is not None]
    if names and not isinstance(err, OutputError) and not any(n in text for n in names):
        text = f"{names[0]}: {text}"
    return text


def _expected() -> tuple[type[BaseException], ...]:
    """The failures bad input explains: values, files, and Hydra / OmegaConf config errors."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    return ValueError, OSError, HydraException, OmegaConfBaseException


def run_command(prog: str, work: Callable[[], object], inputs: Sequence[str | Path] = ()) -> int:
    """Run ``work`` under the contract above: 0 when it returns, else ``SystemExit`` with the
    status (as argparse exits on bad arguments; it passes through Hydra's ``@hydra.main``,
    which would print a traceback for any other exception)."""
    try:
        work()
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        raise SystemExit(EXIT_INTERRUPT) from None
    except _expected() as err:
        print(f"{prog}: error: {one_line(err, inputs)}", file=sys.stderr)
        raise SystemExit(EXIT_INPUT) from None
    except Exception as err:
        if os.environ.get(TRACEBACK_ENV):
            raise
        print(
            f"{prog}: error: {type(err).__name__}: {one_line(err, inputs)} (an unexpected "
            f"failure: {TRACEBACK_ENV}=1 shows where)",
            file=sys.stderr,
        )
        raise SystemExit(EXIT_BUG) from None
    return 0


def _refused(path: Path, code: int, reason: str) -> OutputError:
    """The output ``path`` cannot be written: one line that names it (not an input)."""
    return OutputError(code, reason, str(path))


def _writable(existing: Path) -> bool:
    """Whether files can be made in ``existing`` (a read-only mount says no, also to root)."""
    return os.access(existing, os.W_OK | os.X_OK)


def check_output(
    path: str | Path, suffix: str, inputs: Sequence[str | Path] = (), *, what: str = "output"
) -> Path:
    """``path`` with ``suffix`` (appended when it has another: ``map`` -> ``map.npz``), checked
    before any work: not one of ``inputs``, not a directory, and its directory creatable and
    writable. Returns the path that will be written, for the log to report truthfully."""
    path = Path(path)
    if path.is_dir():  # before the suffix: "-o out" names an existing folder, not out.npz
        raise _refused(path, errno.EISDIR, f"the {what} is a directory: give a file name")
    if path.suffix.lower() != suffix:
        path = path.with_name(path.name + suffix)
    if path.is_dir():
        raise _refused(path, errno.EISDIR, f"the {what} is a directory")
    for src in inputs:
        if src is not None and Path(src).exists() and path.exists() and path.samefile(src):
            raise ValueError(f"{what} {path} is the input {src}: refusing to overwrite it")
    parent = path.parent
    existing = next((p for p in (parent, *parent.parents) if p.exists()), Path("."))
    if not existing.is_dir():
        raise _refused(path, errno.ENOTDIR, f"{existing} is not a directory")
    if not _writable(existing) or (path.exists() and not os.access(path, os.W_OK)):
        raise _refused(path, errno.EACCES, f"{existing} is not writable (read-only?)")
    return path


def check_output_dir(
    path: str | Path, inputs: Sequence[str | Path] = (), *, what: str = "output"
) -> Path:
    """A directory to write into, checked before any work: not one of ``inputs`` (nor inside
    or around one), not a file, and creatable / writable."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise _refused(path, errno.ENOTDIR, f"the {what} directory is a file")
    resolved = path.resolve()
    for src in inputs:
        if src is None:
            continue
        src_ = Path(src).resolve()
        if resolved == src_ or (src_.is_dir() and resolved.is_relative_to(src_)):
            raise ValueError(f"{what} directory {path} is (inside) the input {src}")
    existing = next((p for p in (path, *path.parents) if p.exists()), Path("."))
    if not existing.is_dir() or not _writable(existing):
        raise _refused(path, errno.EACCES, f"{existing} is not writable (read-only?)")
    return path


def configure_logging(quiet: bool, prog: str) -> None:
    """Progress messages of the ``LOGGERS`` on stderr, prefixed with the command's name."""
    for name in LOGGERS:
        logger = logging.getLogger(name)
        logger.handlers.clear()
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter(f"{prog}: %(message)s"))
        logger.addHandler(handler)
        logger.setLevel(logging.WARNING if quiet else logging.INFO)
