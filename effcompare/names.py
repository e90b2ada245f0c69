"""Names are data: the one place that turns an architecture, cycle or log name into a file name.

Every file named from data (``timeseries/<architecture>__<cycle>.csv``, the report's figures, a
sweep's chunk files) goes through :func:`file_name`. The original name stays in the CSVs, the
manifest and the report; only the file name is made safe:

- only ``A-Z a-z 0-9 . _ -`` are kept, every other character (``/``, ``\\``, NUL, spaces,
  non-ASCII) becomes ``_``;
- runs of dots become one dot and leading dots are dropped, so no name is ``.``, ``..``, hidden,
  or holds ``..``;
- at most :data:`MAX_LENGTH` characters; a name that had to be shortened or altered ends in
  ``-`` and 8 hex digits of the sha256 of the original, so two names that differ only in what
  was replaced still get different files;
- never empty (``unnamed-<hash>``).

A name that is already safe and short is used unchanged.
"""

from __future__ import annotations

import hashlib
import re

MAX_LENGTH = 64
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def file_name(name: object, max_length: int = MAX_LENGTH) -> str:
    """The safe file-name form of ``name`` (see the module text); deterministic."""
    text = str(name)
    safe = _UNSAFE.sub("_", text)
    safe = re.sub(r"\.{2,}", ".", safe).lstrip(".")
    if safe == text and 0 < len(safe) <= max_length:
        return safe
    digest = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    stem = safe[: max(1, max_length - 9)].rstrip(".") or "unnamed"
    return f"{stem}-{digest}"
