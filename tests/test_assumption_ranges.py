"""Every assumption of every built-in parameter file is either uncertain or consciously fixed.

A numeric parameter whose source says "assumption" carries ``range = [low, high]`` with a
``range_source`` (what ``effcompare study`` samples and differentiates over), or
``range_source = "fixed: <reason>"`` without a range (a requirement, a sizing axis, a controller
setting, a table breakpoint). The synthetic maps enter through a ranged scale factor on their
losses. No compiling: the files are only read.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from effcompare.errors import InputError
from effcompare.params import load_param_file, unranged_assumptions
from effcompare.paths import ARCHITECTURE_DIR
from effcompare.workday import uncertain_paths

# every parameter file of an architecture (a file with [meta] architecture; the vehicle file is
# checked through the architectures that include it)
FILES = sorted(f for f in Path(ARCHITECTURE_DIR).glob("*.toml") if "architecture =" in f.read_text())
MAP_SCALES = {"loss_map": "loss_scale", "bsfc_map": "bsfc_scale"}


def test_the_built_in_files_are_all_found():
    names = {f.stem for f in FILES}
    assert {"dc_pump", "electric", "electric_24v", "valve_hydrostatic", "valve_hydrostatic_ls"} <= names


@pytest.mark.parametrize("file", FILES, ids=lambda f: f.stem)
def test_every_assumption_is_ranged_or_fixed(file):
    ps = load_param_file(file)
    assert unranged_assumptions(ps) == [], (
        f"{file.name}: give each a range = [low, high] with a range_source, or range_source = 'fixed: <reason>'"
    )
    for k, p in ps.params.items():
        if p.fixed:
            assert p.range_source.split(":", 1)[1].strip(), k  # a reason, not just the word
            assert k not in uncertain_paths(ps)
        if p.range_si is not None:
            assert p.range_source.strip() and not p.fixed, k
            assert k in uncertain_paths(ps)


@pytest.mark.parametrize("file", FILES, ids=lambda f: f.stem)
def test_every_synthetic_map_has_a_ranged_scale_factor(file):
    ps = load_param_file(file)
    maps = [k for k in ps.files if k.rsplit(".", 1)[1] in MAP_SCALES]
    assert maps
    for k in maps:
        prefix, name = k.rsplit(".", 1)
        scale = ps.params[f"{prefix}.{MAP_SCALES[name]}"]
        assert scale.range_si is not None and scale.range_si[0] < 1.0 < scale.range_si[1], k


def _file(tmp_path, line: str) -> Path:
    f = tmp_path / "arch.toml"
    f.write_text('[meta]\nname = "t"\narchitecture = "dc_pump"\n\n[part]\n' + line + "\n")
    return f


def test_an_assumption_without_range_or_marker_is_reported(tmp_path):
    # what the test above catches: a new assumption left without either
    ps = load_param_file(_file(tmp_path, 'x = { value = 2.0, unit = "m", source = "assumption: new" }'))
    assert unranged_assumptions(ps) == ["part.x"]
    ps = load_param_file(_file(tmp_path, 'x = { value = 2.0, unit = "m", source = "paper Table 2" }'))
    assert unranged_assumptions(ps) == []


def test_a_fixed_marker_is_read_and_held_out_of_the_study(tmp_path):
    ps = load_param_file(_file(
        tmp_path, 'x = { value = 2.0, unit = "m", source = "assumption: new", range_source = "fixed: a requirement" }'))
    p = ps.params["part.x"]
    assert p.fixed and p.range_si is None and p.range_source == "fixed: a requirement"
    assert unranged_assumptions(ps) == [] and uncertain_paths(ps) == []
    assert ps.resolved_si()["part.x"]["fixed"] == "fixed: a requirement"


@pytest.mark.parametrize("line, words", [
    ('x = { value = 2.0, unit = "m", source = "assumption", range = [1.0, 3.0], range_source = "fixed: why" }',
     "marks it fixed, yet a 'range' is given"),
    ('x = { value = 2.0, unit = "m", source = "assumption", range_source = "fixed:  " }', "gives no reason"),
    ('x = { value = 2.0, unit = "m", source = "assumption", range_source = "catalogue" }',
     "'range_source' is given without a 'range'"),
])
def test_a_bad_marker_is_an_input_error(tmp_path, line, words):
    with pytest.raises(InputError, match="part.x") as exc:
        load_param_file(_file(tmp_path, line))
    assert words in str(exc.value)


def test_study_ends_option_is_checked(capsys):
    from effcompare.cli import main

    assert main(["study", "--ends", "-1"]) == 2
    assert "--ends" in capsys.readouterr().err
