"""Reading text input files and checking output paths, with errors that name the file (and line).

Every reader of a text input (KITTI files, seqmaps, pose files, launch files) goes through
`read_text`: a file that cannot be read, or whose bytes are not UTF-8, is an InputError naming the
file (and the line of the first bad byte), never a traceback. Every command checks where it will
write (`check_output_folder`, `check_output_file`) before it starts the work, so a wrong `--out`
or `--json` stops it at once instead of after minutes of work with half of the outputs written.
"""

from __future__ import annotations

import os
from pathlib import Path

from pipeline.errors import InputError


def read_text(path: str | os.PathLike) -> str:
    """A whole UTF-8 text file; an unreadable or non-UTF-8 one is an InputError naming it (and the line)."""
    path = str(path)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", path) from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise InputError(
            f"not UTF-8 text: byte 0x{data[exc.start]:02x} at column {column} ({exc.reason})", path, line
        ) from None


def check_output_folder(path: str | os.PathLike, option: str) -> None:
    """`path` can be a folder this process writes into: an existing folder, or one that can be
    created (its nearest existing ancestor is a writable folder). Else an InputError naming the
    option and the path."""
    path = Path(path)
    if path.exists():
        if not path.is_dir():
            raise InputError(f"{option} must be a folder, but this is a file", str(path))
        if not os.access(path, os.W_OK | os.X_OK):
            raise InputError(f"{option}: the folder is not writable", str(path))
        return
    _check_creatable(path, option)


def check_output_file(path: str | os.PathLike, option: str) -> None:
    """`path` can be (re)written as a file: not a folder, and in a folder that exists or can be created."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{option} must be a file, but this is a folder", str(path))
    check_output_folder(path.parent, f"{option} (its folder)")


def _check_creatable(path: Path, option: str) -> None:
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise InputError(f"{option}: cannot create a folder under {ancestor}, which is a file", str(path))
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise InputError(f"{option}: cannot create it, {ancestor} is not writable", str(path))
