"""Output paths checked before the work that fills them: every command that writes uses these.

A folder or file that cannot be written (an existing file where a folder is wanted, a
path under a file, no permission, a read-only file system, a name over the file system's
limit) raises OutputPathError naming the flag and the path, before minutes of
simulation or benchmarking are spent.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterable

from .errors import OutputPathError

_NAME_MAX_DEFAULT = 255  # bytes per path component on Linux, macOS and Windows file systems


def _name_max(folder: Path) -> int:
    try:
        return int(os.pathconf(folder, "PC_NAME_MAX"))
    except (OSError, ValueError, AttributeError):
        return _NAME_MAX_DEFAULT


def _exists(path: Path) -> bool:
    try:
        return path.exists()
    except OSError:  # a name over the limit: it cannot exist
        return False


def _existing_ancestor(path: Path) -> Path:
    a = path
    while not _exists(a) and a != a.parent:
        a = a.parent
    return a


def _check_parent_chain(path: Path, flag: str, shown: Path) -> None:
    """Every existing ancestor of path (it does not exist yet) is a folder."""
    a = _existing_ancestor(path)
    if not a.is_dir():
        raise OutputPathError(flag, shown, f"{str(a)!r} is a file, not a folder")


def _check_names(path: Path, names: Iterable[str], flag: str, shown: Path) -> None:
    a = _existing_ancestor(path)
    limit = _name_max(a if a.is_dir() else a.parent)
    for name in (*path.parts, *names):
        if len(os.fsencode(name)) > limit:
            raise OutputPathError(flag, shown, f"the name {name[:40]!r}... is {len(os.fsencode(name))} bytes; "
                                  f"the file system allows at most {limit} per name (use a shorter name)")


def _probe(folder: Path, flag: str, shown: Path) -> None:
    """Create and remove a file in folder: the only test that holds for root and read-only mounts."""
    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".tankctl-probe-"):
            pass
    except OSError as exc:
        raise OutputPathError(flag, shown, f"cannot write into {str(folder)!r}: {exc.strerror or exc}") from None


def output_dir(path: str | os.PathLike, flag: str, files: Iterable[str] = ()) -> Path:
    """Check (and create) the output folder `path` for `flag`, which will hold `files`."""
    shown = Path(path)
    p = Path(os.path.abspath(shown))
    _check_names(p, files, flag, shown)
    if p.exists() and not p.is_dir():
        raise OutputPathError(flag, shown, "is an existing file; expected a folder (created if missing)")
    _check_parent_chain(p, flag, shown)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(flag, shown, f"cannot create the folder: {exc.strerror or exc}") from None
    _probe(p, flag, shown)
    for name in files:
        if (p / name).is_dir():
            raise OutputPathError(flag, shown, f"{name!r} in it is a folder; it would be overwritten by a file")
    return shown


def output_file(path: str | os.PathLike, flag: str) -> Path:
    """Check the output file `path` for `flag` (its folder is created if missing)."""
    shown = Path(path)
    p = Path(os.path.abspath(shown))
    _check_names(p.parent, (p.name,), flag, shown)
    if p.is_dir():
        raise OutputPathError(flag, shown, "is a folder; expected a file name")
    _check_parent_chain(p.parent, flag, shown)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(flag, shown, f"cannot create its folder: {exc.strerror or exc}") from None
    _probe(p.parent, flag, shown)
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(flag, shown, "exists and is not writable")
    return shown
