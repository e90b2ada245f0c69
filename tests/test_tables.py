"""The header-CSV reader (effcompare/tables.py) against a line-by-line reference reader.

The reference is the plain definition of the format: ``str.splitlines``, the csv module, Python's
``float`` per cell. Generated tables (seeded: the seed is printed) mix the cells the readers meet:
numbers in many spellings, empty cells, spaces, ``nan``/``inf``, words, quotes, short and long
rows, blank and ``#`` lines, CRLF, three delimiters; parse_table must give the same header keys,
column names, line numbers, field counts, values and first bad cell as the reference, on its
pandas path and its csv-module path alike.
"""

from __future__ import annotations

import csv
import math
import os
import random

import numpy as np
import pytest

from effcompare.errors import InputError
from effcompare.tables import parse_table

SEED = int(os.environ.get("EFFCOMPARE_TABLES_SEED", "20"))
CELLS = ["0", "1", "-2.5", "1e-3", "3.0E5", " 4.25 ", "+7", ".5", "12.", "1_0", "", "  ", "nan", "inf", "-Infinity",
         "abc", "true", "1,5", '"6.5"', "99999999999999999999", "0x10", "1e400", "2.000000000000001"]
NUMS = ["0", "1", "-2.5", "1e-3", "3.0E5", "7.125", "12.", ".5", "-0.0001"]


def reference(text: str, delimiter: str, columns: list[str]) -> dict:
    header: dict[str, str] = {}
    names, header_line, body, lines = None, 0, [], []
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            if names is None:
                key, sep, value = s[1:].partition(":")
                if sep:
                    header[key.strip()] = value.strip()
            continue
        if names is None:
            names = [c.strip() for c in next(csv.reader([line], delimiter=delimiter))]
            header_line = i
            continue
        body.append(line)
        lines.append(i)
    rows = list(csv.reader(body, delimiter=delimiter))
    out = {"header": header, "names": names, "header_line": header_line, "lines": lines,
           "fields": [len(r) for r in rows], "columns": {}}
    for c in columns:
        if c not in names:
            continue
        j = names.index(c)
        values, empty, bad = [], [], None
        for k, r in enumerate(rows):
            cell = r[j].strip() if j < len(r) else ""
            empty.append(cell == "")
            try:
                x = float(cell) if cell else math.nan
            except ValueError:
                x = math.nan
                bad = bad or (k, cell, "number")
            if cell and not math.isfinite(x):
                bad = bad or (k, cell, "finite")
            values.append(x)
        out["columns"][c] = (np.asarray(values), np.asarray(empty, dtype=bool), bad)
    return out


def generate(rng: random.Random) -> tuple[str, str, list[str]]:
    delimiter = rng.choice([",", ";", "\t"])
    width = rng.randint(1, 4)
    names = [f"c{j}" for j in range(width)]
    clean = rng.random() < 0.5  # numbers only, one block: the pandas path
    lines = ["# name: t", "# source: generated : with a colon", "# a comment"][: rng.randint(0, 3)]
    lines.append(delimiter.join(names))
    for _ in range(rng.randint(0, 40)):
        if not clean and rng.random() < 0.1:
            lines.append(rng.choice(["", "   ", "# later: not a header key", "  #x"]))
            continue
        n = width if clean or rng.random() < 0.85 else rng.randint(1, width + 2)
        pool = NUMS if clean else CELLS
        cells = [rng.choice(pool) for _ in range(n)]
        lines.append(delimiter.join(c.replace(",", delimiter) if delimiter != "," else c for c in cells))
    end = "\r\n" if rng.random() < 0.2 else "\n"
    return end.join(lines) + (end if rng.random() < 0.7 else ""), delimiter, names


def test_parse_table_matches_reference():
    print(f"EFFCOMPARE_TABLES_SEED={SEED}")
    rng = random.Random(SEED)
    for case in range(300):
        text, delimiter, names = generate(rng)
        ref = reference(text, delimiter, names + ["absent"])
        got = parse_table(text, "gen.csv", columns=names + ["absent"], delimiter=delimiter)
        what = f"case {case}, seed {SEED}: {text!r}"
        assert got.header == ref["header"], what
        assert got.names == ref["names"] and got.header_line == ref["header_line"], what
        assert got.lines.tolist() == ref["lines"] and got.fields.tolist() == ref["fields"], what
        assert set(got.values) == set(ref["columns"]), what
        for c, (values, empty, bad) in ref["columns"].items():
            np.testing.assert_array_equal(got.empty[c], empty, err_msg=what)
            ok = ~empty & np.isfinite(values)
            np.testing.assert_array_equal(got.values[c][ok], values[ok], err_msg=what)
            b = got.first_bad(c, empty_ok=True)
            assert (None if b is None else (b.row, b.text, b.kind)) == bad, (c, what)


def test_messages_and_no_rows():
    t = parse_table("# name: x\na,b\n1,2\n3,zz\n4\n", "f.csv")
    with pytest.raises(InputError, match=r"f.csv: column 'b', data row 2: value 'zz' is not a number"):
        t.numbers("b")
    with pytest.raises(InputError, match=r"data row 3 has 1 fields, the header has 2"):
        t.check_fields()
    with pytest.raises(InputError, match=r"column 'a', data row 2: value 'inf' is not finite"):
        parse_table("a\n1\ninf\n", "f.csv").numbers("a")
    assert parse_table("a\n1\n\n2\n", "f.csv").numbers("a").tolist() == [1.0, 2.0]
    with pytest.raises(InputError, match="f.csv: nothing here"):
        parse_table("# only: a header\n\n", "f.csv", no_rows="nothing here")
