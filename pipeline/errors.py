"""Errors about bad input that name where the problem is."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input data. The message names the file and line (or key / field) at fault."""

    def __init__(self, message: str, path: str | None = None, line: int | None = None):
        self.path = path
        self.line = line
        where = ""
        if path is not None:
            where = f"{path}:{line}: " if line is not None else f"{path}: "
        super().__init__(f"{where}{message}")
