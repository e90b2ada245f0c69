"""Errors that the command line turns into exit status 2 (bad input) or 1 (run failed)."""

from __future__ import annotations

import errno
import os
from collections.abc import Iterable


class InputError(Exception):
    """Bad input: a file, key or value that does not fit.

    The message is one sentence naming the file, the key and the value received, and what is
    allowed. The CLI prints it and exits with status 2, without a traceback.
    """

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.file = file
        self.key = key
        prefix = f"{short(file)}: " if file else ""
        super().__init__(prefix + message)


def require_columns(columns: Iterable[str], required: Iterable[str], where: str) -> None:
    """A CSV header must name every required column: InputError naming the first one missing."""
    for req in required:
        if req not in columns:
            raise InputError(
                f"column '{req}' is missing (found {', '.join(columns)}; required {', '.join(required)})",
                file=where,
                key=req,
            )


class RunError(Exception):
    """The run itself failed (exit status 1)."""


def short(text: str, limit: int = 240) -> str:
    """``text`` as a message names it: at most ``limit`` characters (a generated path can be
    thousands), its start and end kept, on one line."""
    # on one line, and printable whatever the stream's encoding (a lone surrogate from an
    # undecodable command-line byte, a control character) as a backslash escape
    text = " ".join(str(text).splitlines()).encode("utf-8", "backslashreplace").decode("utf-8")
    return text if len(text) <= limit else f"{text[: limit // 2]}...{text[-limit // 3:]}"


# what a path given as input can be wrong by (bad input, exit 2); other OSErrors are faults of
# the machine (exit 1: an I/O error, a full disk)
BAD_PATH = {errno.ENAMETOOLONG, errno.EACCES, errno.EPERM, errno.ENOTDIR, errno.ELOOP, errno.EINVAL, errno.ENOENT,
            errno.EISDIR, errno.ENXIO}


def path_error(exc: OSError, where: str, what: str = "file") -> Exception:
    """The error for an input ``what`` at ``where`` that cannot be read: InputError (exit 2) when the
    path is wrong as given (too long, not permitted, under a file, missing), RunError otherwise."""
    reason = exc.strerror or type(exc).__name__
    if exc.errno in BAD_PATH:
        return InputError(f"the {what} cannot be read ({reason})", file=where)
    return RunError(f"{short(where)}: the {what} cannot be read ({reason})")


def exists(path: str | os.PathLike) -> bool:
    """``os.path.exists`` that is False for a path the system refuses (a name too long)."""
    try:
        return os.path.exists(path)
    except (OSError, ValueError):
        return False


def csv_rows(lines: Iterable[str], where: str, delimiter: str = ",") -> list[list[str]]:
    """The rows of CSV ``lines``: InputError for what the csv module refuses (a field over its
    size limit, a delimiter it cannot use)."""
    import csv

    try:
        return list(csv.reader(lines, delimiter=delimiter))
    except (csv.Error, TypeError) as exc:
        raise InputError(f"is not a CSV file it can read ({exc})", file=where) from None
