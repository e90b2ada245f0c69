"""Header-CSV tables: the one reader of every CSV with ``# key: value`` header lines.

Cycle files (effcompare/cycles.py), measured logs (effcompare/logs.py), BSFC maps and
full-load curves (effcompare/engine.py) and pump loss maps (effcompare/components/loss_map.py)
share one layout::

    # key: value          header lines before the column row (a '#' line without ':' is a comment)
    col_a,col_b,...       the column row
    1.0,2.0,...           one row per point; blank lines and '#' lines are skipped

:func:`parse_table` splits the text into lines once and converts the columns asked for with
pandas' C parser (a whole-shift log of 2.9 million rows in seconds); a cell that parser does
not take as a number is looked at again with Python's ``float`` (so ``nan``, ``1_0`` and spaces
read as they always did), and only those cells. Data rows with quotes or a NUL byte, or a
delimiter outside ``, ; TAB |``, are split by the csv module instead (the same rows, slower).
Measured on the 8-hour 100 Hz shift log (88.5 MB, 2.88 million rows; effcompare/bounds.py):
about 9 s and 0.94 GB peak for ``load_log``; 37 s and 2.4 GB when its data rows hold quotes.

Values are float64 with NaN for an empty cell or a row too short to have one; each kind's reader
decides whether an empty cell is a missing sample (a log) or an error (a cycle file). Every
problem is an :class:`~effcompare.errors.InputError` naming the file, the column, the row and
the value.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import re
from collections.abc import Callable, Iterable

import numpy as np

from .errors import InputError, csv_rows

FAST_DELIMITERS = ",;\t|"


@dataclasses.dataclass(frozen=True)
class BadCell:
    """The first cell of a column that is not a finite number: data row ``row`` (0-based),
    its ``text`` (stripped; None until :func:`parse_table` looks it up) and ``kind``:
    ``"number"`` (not a number) or ``"finite"``."""

    row: int
    text: str | None
    kind: str


@dataclasses.dataclass(frozen=True, eq=False)
class Table:
    """A parsed header-CSV: ``header`` (the ``# key: value`` lines before the column row),
    ``names`` (the column row, stripped), ``header_line`` (its line number in the file),
    ``lines`` (the file line number of each data row), ``fields`` (the number of fields of each
    data row) and the float values of the columns that were asked for."""

    where: str
    header: dict[str, str]
    names: list[str]
    header_line: int
    lines: np.ndarray
    fields: np.ndarray
    values: dict[str, np.ndarray]
    bad: dict[str, BadCell | None]
    empty: dict[str, np.ndarray]

    @property
    def rows(self) -> int:
        return int(self.lines.size)

    def check_fields(self, label: str = "data row") -> None:
        """InputError for the first data row whose number of fields is not the column row's."""
        wrong = np.nonzero(self.fields != len(self.names))[0]
        if wrong.size:
            k = int(wrong[0])
            raise InputError(f"{label} {k + 1} has {int(self.fields[k])} fields, the header has {len(self.names)}",
                             file=self.where, key=f"{label.split()[-1]} {k + 1}")

    def numbers(self, name: str, *, empty_ok: bool = False) -> np.ndarray:
        """Column ``name`` as floats: InputError for the first cell that is not a finite number
        (an empty cell too, unless ``empty_ok``: then it is NaN)."""
        first = self.first_bad(name, empty_ok=empty_ok)
        if first is not None:
            what = "is not a number" if first.kind == "number" else "is not finite"
            raise InputError(f"column '{name}', data row {first.row + 1}: value '{first.text}' {what}",
                             file=self.where, key=name)
        return self.values[name]

    def first_bad(self, name: str, *, empty_ok: bool = False) -> BadCell | None:
        """The first cell of column ``name`` that is not a finite number (or empty, unless
        ``empty_ok``), or None."""
        bad = self.bad[name]
        if not empty_ok:
            gaps = np.nonzero(self.empty[name])[0]
            if gaps.size and (bad is None or int(gaps[0]) < bad.row):
                return BadCell(int(gaps[0]), "", "number")
        return bad


# what keeps a text off the plain path: a line break other than \n, a NUL, other control characters
_ODD = "\r\x00\x0b\x0c\x1c\x1d\x1e\x1f"
# a blank or '#' line among the data rows
_GAP = re.compile(r"(?:^|\n)[ \t]*(?:#|\n|$)")


def _gap(rest: str) -> bool:
    """Whether the data rows ``rest`` hold a blank or '#' line (substring scans first: a regular
    expression over a whole-shift log takes seconds)."""
    if not rest or rest[0] in "#\n" or "\n\n" in rest or "\n#" in rest:
        return True
    if rest[0] in " \t" or "\n " in rest or "\n\t" in rest:
        return _GAP.search(rest) is not None
    return False


def parse_table(text: str, where: str, *, columns: Iterable[str] | None = None, delimiter: str = ",",
                no_rows: str = "has no rows") -> Table:
    """The table in ``text`` (``where`` names the file in messages): the header keys, the
    column row, and the values of ``columns`` (default: every column; a name the column row
    lacks is left out, for the caller to report). ``no_rows``: the message when the text has no
    column row.

    Lines are what ``str.splitlines`` makes of the text. An ASCII text whose data rows are one
    block (no blank or ``#`` line among them, no quotes) goes to pandas in one piece, its
    fields counted with numpy: no Python object per row."""
    if "\r" in text:
        text = text.replace("\r\n", "\n")
    if delimiter in FAST_DELIMITERS and text.isascii() and not any(c in text for c in _ODD):
        table = _plain(text, where, columns, delimiter, no_rows)
        if table is not None:
            return table
    header: dict[str, str] = {}
    names: list[str] | None = None
    header_line = 0
    body: list[str] = []
    lineno: list[int] = []
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s[0] == "#":
            if names is None:
                _header_line(s, header)
            continue
        if names is None:
            names = [c.strip() for c in csv_rows([line], where, delimiter)[0]]
            header_line = i
            continue
        body.append(line)
        lineno.append(i)
    if names is None:
        raise InputError(no_rows, file=where)
    index = _index(names, columns)
    fast = delimiter in FAST_DELIMITERS and not any('"' in ln or "\x00" in ln for ln in body)
    cells: dict[str, np.ndarray] | None = None
    fields = np.zeros(0, dtype=np.int64)
    line_of = None
    if fast:
        fields = np.fromiter((ln.count(delimiter) + 1 for ln in body), dtype=np.int64, count=len(body))
        width = int(fields.max()) if fields.size else 1
        cells = _pandas_cells("\n".join(body).encode("utf-8"), len(body), delimiter, width, index)
        line_of = body.__getitem__ if cells is not None else None
    if cells is None:
        rows = csv_rows(body, where, delimiter)
        fields = np.asarray([len(r) for r in rows], dtype=np.int64)
        cells = {c: np.asarray([r[j] if j < len(r) else "" for r in rows], dtype=object) for c, j in index.items()}
    return _finish(where, header, names, header_line, np.asarray(lineno, dtype=np.int64), fields, cells, index,
                   delimiter, line_of)


def _header_line(s: str, header: dict[str, str]) -> None:
    key, sep, value = s[1:].partition(":")
    if sep:
        header[key.strip()] = value.strip()


def _index(names: list[str], columns: Iterable[str] | None) -> dict[str, int]:
    return {c: names.index(c) for c in (names if columns is None else columns) if c in names}


def _plain(text: str, where: str, columns: Iterable[str] | None, delimiter: str, no_rows: str) -> Table | None:
    """The table of an ASCII text with \\n line breaks only, when its data rows are one block
    after the column row (else None: :func:`parse_table` goes line by line)."""
    header: dict[str, str] = {}
    names: list[str] | None = None
    pos, i, n = 0, 0, len(text)
    while pos < n:
        end = text.find("\n", pos)
        end = n if end < 0 else end
        line = text[pos:end]
        i += 1
        pos = end + 1
        s = line.strip()
        if not s:
            continue
        if s[0] == "#":
            _header_line(s, header)
            continue
        names = [c.strip() for c in csv_rows([line], where, delimiter)[0]]
        break
    if names is None:
        raise InputError(no_rows, file=where)
    rest = text[pos:].rstrip()
    if '"' in rest or _gap(rest):  # quoted cells: the csv module
        return None
    index = _index(names, columns)
    data = rest.encode("ascii")
    raw = np.frombuffer(data, dtype=np.uint8)
    breaks = np.flatnonzero(raw == 10)
    ends = np.append(breaks, raw.size)
    fields = np.diff(np.searchsorted(np.flatnonzero(raw == ord(delimiter)), ends), prepend=0) + 1
    del raw
    cells = _pandas_cells(data, ends.size, delimiter, int(fields.max()), index)
    del data
    if cells is None:
        return None
    starts = np.concatenate([[0], breaks + 1])
    return _finish(where, header, names, i, i + 1 + np.arange(ends.size, dtype=np.int64), fields, cells, index,
                   delimiter, lambda k: rest[int(starts[k]):int(ends[k])])


def _finish(where: str, header: dict[str, str], names: list[str], header_line: int, lines: np.ndarray,
            fields: np.ndarray, cells: dict[str, np.ndarray], index: dict[str, int], delimiter: str,
            line_of: Callable[[int], str] | None) -> Table:
    """The Table of ``cells``; ``line_of`` (data row -> its line) where pandas read the cells:
    a bad cell's text is taken from the line as the file has it (pandas shows 'true' as True)."""
    values, bad, empty = {}, {}, {}
    for c, col in cells.items():
        values[c], empty[c], bad[c] = _floats(col)
        b = bad[c]
        if b is not None and line_of is not None:
            row = line_of(b.row).split(delimiter)
            bad[c] = dataclasses.replace(b, text=row[index[c]].strip())
    return Table(where=where, header=header, names=names, header_line=header_line, lines=lines, fields=fields,
                 values=values, bad=bad, empty=empty)


def _pandas_cells(body: bytes, rows: int, delimiter: str, width: int,
                  index: dict[str, int]) -> dict[str, np.ndarray] | None:
    """The columns ``index`` of the ``rows`` data lines ``body`` (UTF-8) through pandas' C parser:
    float64 columns, or object columns (strings) where a cell is not a number to that parser;
    None where it refuses the text (the csv module reads it instead)."""
    import pandas as pd

    if not index:
        return {}
    if not rows:
        return {c: np.zeros(0, dtype=object) for c in index}
    try:
        frame = pd.read_csv(io.BytesIO(body), sep=delimiter, header=None, names=list(range(width)),
                            usecols=sorted(set(index.values())), keep_default_na=False, na_values=[""],
                            skip_blank_lines=False, quoting=csv.QUOTE_NONE, engine="c")
    except (ValueError, pd.errors.ParserError, OverflowError, MemoryError):
        return None
    if len(frame) != rows:
        return None
    out = {}
    for c, j in index.items():
        s = frame[j]
        out[c] = s.to_numpy(dtype=np.float64) if s.dtype.kind in "fiu" else s.to_numpy(dtype=object)
    return out


def _floats(col: np.ndarray) -> tuple[np.ndarray, np.ndarray, BadCell | None]:
    """(values, empty, first bad cell) of one column: float64 with NaN for empty cells."""
    if col.dtype == np.float64:
        values = col
        empty = np.isnan(values)
    else:
        import pandas as pd

        text = pd.Series(col, dtype=object).fillna("").astype(str)
        stripped = text.str.strip()
        empty = (stripped == "").to_numpy()
        values = pd.to_numeric(stripped.where(~empty, "nan"), errors="coerce").to_numpy(dtype=np.float64, copy=True)
        # what the vectorised conversion did not take: Python's float decides (nan, 1_0, ...)
        not_number = None
        for k in np.nonzero(np.isnan(values) & ~empty)[0]:
            try:
                x = float(stripped.iat[int(k)])
            except (ValueError, OverflowError):
                not_number = int(k) if not_number is None else not_number
                continue
            values[k] = x
        return _first(values, empty, not_number, stripped)
    return _first(values, empty, None, None)


def _first(values: np.ndarray, empty: np.ndarray, not_number: int | None, text) -> tuple:
    """The first of: the cell at ``not_number``, a cell that is not finite (NaN, inf)."""
    blown = np.nonzero(~np.isfinite(values) & ~empty)[0]
    k_inf = int(blown[0]) if blown.size else None
    if not_number is not None and (k_inf is None or not_number <= k_inf):
        return values, empty, BadCell(not_number, str(text.iat[not_number]), "number")
    if k_inf is not None:
        shown = str(text.iat[k_inf]) if text is not None else None
        return values, empty, BadCell(k_inf, shown, "finite")
    return values, empty, None

