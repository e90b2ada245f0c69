"""Errors that the command line turns into exit status 2 (bad input) or 1 (run failed)."""

from __future__ import annotations


class InputError(Exception):
    """Bad input: a file, key or value that does not fit.

    The message is one sentence naming the file, the key and the value received, and what is
    allowed. The CLI prints it and exits with status 2, without a traceback.
    """

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.file = file
        self.key = key
        prefix = f"{file}: " if file else ""
        super().__init__(prefix + message)


def require_columns(columns, required, where: str) -> None:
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
