"""The sizing report's contour axes in the units of the parameter files, from sweep.csv's values
(SI, displacements per revolution: results contract)."""

from __future__ import annotations

import pytest

from effcompare.report.sweep import _display


@pytest.mark.parametrize(
    ("unit", "csv_value", "shown"),
    [("cm^3/rev", 1.4e-5, 14.0), ("bar", 2.5e7, 250.0), ("mm/rev", 0.0125, 12.5), ("N*m/A", 0.24, 0.24)],
)
def test_axis_values_are_shown_in_the_files_unit(unit, csv_value, shown):
    factor, label = _display({"axes": {"p": {"values_si": [], "unit": unit}}}, "p")
    assert label == unit and csv_value * factor == pytest.approx(shown, rel=1e-12)


def test_an_axis_without_a_unit_stays_in_si():
    assert _display({"axes": {"p": {"values_si": []}}}, "p") == (1.0, "SI")
    assert _display({"axes": {}}, "p") == (1.0, "SI")
    assert _display({"axes": {"p": {"unit": "no such unit"}}}, "p") == (1.0, "SI")
