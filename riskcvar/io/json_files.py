"""Small JSON files beside a model (an alpha calibration, a fallback rule): written readable and
whole, read with one error that names the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from riskcvar.io.files import atomic_write_text


def write_json(path: str | Path, data: Any) -> Path:
    """``data`` as indented JSON at ``path`` (its folder made; written atomically, ``riskcvar.io.
    files``); returns the path."""
    return atomic_write_text(path, json.dumps(data, indent=1) + "\n")


def read_json(path: str | Path, what: str, error: type[Exception] = ValueError) -> Any:
    """The JSON of the file at ``path``; a missing file is ``FileNotFoundError``, an unreadable
    or malformed one ``error`` naming the file and ``what`` it should be."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no {what} file at {path}")
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as err:
        raise error(f"{path}: not a JSON {what} file ({err})") from None
