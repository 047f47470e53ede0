"""Files and directories named on the command line, checked before anything runs.

Each check raises :class:`InputError` with one line that names the path and what is wrong with
it (the CLI prints it and exits 2), so that a typo is found before a mission or a batch of
runs, not after, and nothing is created outside what the user named:

- an input file must exist, be a regular file and be readable;
- an output file's directory must already exist and be writable (it is not created: a
  ``--json`` path with a misspelt directory is refused, not made);
- an output directory is created if missing, with its missing parents, unless something on the
  way is not a directory or the nearest existing one is not writable.
"""

from __future__ import annotations

import os
from pathlib import Path

from companion.errors import InputError

__all__ = ["input_file", "output_dir", "output_file"]


def input_file(path: str | os.PathLike[str], what: str = "file") -> Path:
    """``path`` as a Path if it is a readable regular file; InputError otherwise."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such {what}")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, not a {what}")
    if not p.is_file():
        raise InputError(f"{p}: not a regular file")
    try:
        with p.open("rb"):
            pass
    except OSError as exc:
        raise InputError(f"{p}: cannot read it: {exc.strerror or exc}") from exc
    return p


def _nearest_existing(p: Path) -> Path:
    q = p
    while not q.exists() and q != q.parent:
        q = q.parent
    return q


def output_file(path: str | os.PathLike[str], option: str = "--json") -> Path:
    """``path`` as a Path if a file can be written there: its directory exists and is writable,
    and ``path`` itself is not a directory; InputError otherwise."""
    p = Path(path)
    parent = p.parent
    if p.is_dir():
        raise InputError(f"{option} {p}: is a directory; name a file in it")
    if not parent.exists():
        existing = _nearest_existing(parent)
        if existing.exists() and not existing.is_dir():
            raise InputError(f"{option} {p}: {existing} is a file, not a directory")
        raise InputError(f"{option} {p}: no directory {parent} (create it first)")
    if not parent.is_dir():
        raise InputError(f"{option} {p}: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{option} {p}: cannot write in {parent}")
    return p


def output_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """``path`` as a Path if it is, or can be made, a writable directory (not made here);
    InputError otherwise."""
    p = Path(path)
    existing = _nearest_existing(p)
    if not existing.is_dir():
        raise InputError(f"{option} {p}: {existing} is a file, not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f"{option} {p}: cannot write in {existing}")
    return p
