"""The summary columns are declared once (effcompare/columns.py), in a module the report can load
without the simulation."""

import subprocess
import sys

from effcompare import cases, columns
from effcompare.report import loading


def test_writer_and_reader_share_one_declaration():
    assert cases.SUMMARY_COLUMNS is columns.SUMMARY_COLUMNS
    assert cases.EXTRA_COLUMNS is columns.EXTRA_COLUMNS
    assert cases.MIX_COLUMNS is columns.MIX_COLUMNS
    assert loading.NUMERIC_COLUMNS is columns.NUMERIC_COLUMNS
    assert loading.TEXT_COLUMNS is columns.TEXT_COLUMNS


def test_every_column_is_named_once_and_read_as_text_or_number():
    written = (*columns.SUMMARY_COLUMNS, *columns.EXTRA_COLUMNS)
    assert len(set(written)) == len(written), [c for c in written if written.count(c) > 1]
    assert set(columns.TEXT_COLUMNS) - {"weights"} <= set(written)  # weights: mix.csv's own
    assert set(columns.NUMERIC_COLUMNS) | set(columns.TEXT_COLUMNS) | {"variant"} >= set(written)
    assert not set(columns.NUMERIC_COLUMNS) & set(columns.TEXT_COLUMNS)
    assert set(columns.REQUIRED_COLUMNS) <= set(columns.SUMMARY_COLUMNS)


def test_columns_and_report_import_neither_jax_nor_the_solver():
    code = ("import sys, effcompare.columns, effcompare.report.document; "
            "print(sorted(m for m in sys.modules if m == 'jax' or m.startswith(('jax.', 'effcompare.solver', "
            "'effcompare.cases'))))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "[]"
