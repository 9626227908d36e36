"""The error a library caller gets for bad input, as the commands do: ``InputError`` names the
file (``path``) or the value it is about and says what is wrong in words. It is a
``ValueError``, so code that caught those before still does; the commands turn it into one line
and exit 2 (``riskcvar.cli``)."""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Input riskcvar refuses: a file it cannot read or that is not what it claims, a cloud
    that is no physical point cloud, a value out of range. ``path``: the file, when one."""

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        super().__init__(message)
        self.path = None if path is None else Path(path)
