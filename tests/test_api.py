"""The Python API as a notebook uses it: the same numbers and files as the command line."""

import numpy as np
import pandas as pd
import pytest

import effcompare as ec
from effcompare.cli import main
from effcompare.cycles import load_cycle
from effcompare.errors import InputError

SHORT = pd.DataFrame({  # 3 s at standstill: 0 -> 10 deg and back
    "time_s": [0.0, 0.5, 1.5, 2.5, 3.0],
    "articulation_cmd_deg": [0.0, 0.0, 10.0, 0.0, 0.0],
    "speed_kmh": [0.0] * 5,
    "engine_speed_rpm": [1500.0] * 5,
    "engine_base_torque_Nm": [0.0] * 5,
})
SHORT.attrs.update(name="short_ramp", source="tests/test_api.py")


def _same_row(api: pd.Series, cli: pd.Series):
    for col, value in cli.items():
        if isinstance(value, str) or pd.isna(value):
            # an empty text field and a missing number are the same empty CSV cell
            empty_api = pd.isna(api[col]) or api[col] == ""
            assert (empty_api and pd.isna(value)) or str(api[col]) == str(value), col
        else:
            assert float(api[col]) == pytest.approx(float(value), rel=1e-9, abs=1e-12), col


def test_listing_and_parameters():
    assert "dc_pump" in ec.list_architectures() and "static_loading" in ec.list_cycles()
    table = ec.parameters("dc_pump")
    assert list(table.columns[:4]) == ["path", "value", "unit", "source"]
    assert table.set_index("path").loc["pump.displacement", "unit"] == "cm^3/rev"
    loss = table.set_index("path").loc["pump.loss_scale"]  # an uncertain value: its range, in its unit
    assert (loss["range_low"], loss["range_high"]) == (0.7, 1.3) and loss["range_source"]


def test_simulate_equals_the_command_line(tmp_path):
    run = ec.simulate("dc_pump", "static_loading", overrides={"pump.displacement": "14 cm^3/rev"})
    assert run.summary["status"] in ("ok", "infeasible") and run.summary["fuel_g"] > 0  # 14 cm^3/rev lags the command
    assert {"time_s", "p_A_bar", "p_B_bar"} <= set(run.timeseries.columns)
    d = tmp_path / "cli"
    assert main(["simulate", "-a", "dc_pump", "-c", "static_loading", "--set", "pump.displacement=14 cm^3/rev",
                 "-o", str(d)]) == 0
    _same_row(run.summary, pd.read_csv(d / "summary.csv", keep_default_na=False, na_values=[""]).iloc[0])
    out = run.write(tmp_path / "api")
    for name in ("summary.csv", "manifest.json", "timeseries/dc_pump__static_loading.csv"):
        assert (out / name).is_file(), name
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in d.iterdir())
    assert (out / "summary.csv").read_text() == (d / "summary.csv").read_text()


def test_a_dataframe_cycle_equals_its_file(tmp_path):
    f = tmp_path / "short_ramp.csv"
    f.write_text(f"# name: short_ramp\n# source: tests/test_api.py\n{SHORT.to_csv(index=False)}")
    from effcompare.cycles import as_cycle

    a, b = as_cycle(SHORT), load_cycle(f)
    assert (a.name, a.mechanics, a.source) == (b.name, b.mechanics, b.source)
    for field in ("time", "articulation_cmd", "speed", "engine_speed", "base_torque"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    bad = SHORT.assign(time_s=[0.0, 0.5, 0.5, 2.5, 3.0])
    with pytest.raises(InputError, match="time_s.*strictly increasing"):
        as_cycle(bad)
    with pytest.raises(InputError, match="engine_speed_rpm"):
        as_cycle(SHORT.drop(columns="engine_speed_rpm"))


def test_compare_and_size_on_a_dataframe_cycle(tmp_path):
    cmp = ec.compare(["dc_pump"], [SHORT], weights={"short_ramp": 1.0})
    assert list(cmp.summary.cycle) == ["short_ramp"] and cmp.summary.status.iloc[0] == "ok"
    assert ("dc_pump", "short_ramp") in cmp.timeseries and cmp.mix.cycle.iloc[0] == "weighted_mix"
    out = cmp.write(tmp_path / "cmp")
    assert {"summary.csv", "mix.csv", "manifest.json", "timeseries"} <= {p.name for p in out.iterdir()}

    sw = ec.size("dc_pump", [SHORT], grid={"pump.displacement": ["16 cm^3/rev", 20e-6]})
    assert len(sw.sweep) == 2 and set(sw.sweep.status) <= {"ok", "infeasible", "failed"}
    np.testing.assert_allclose(sw.sweep["pump.displacement"], [16e-6, 20e-6], rtol=1e-12)
    if (sw.sweep.status == "ok").any():
        assert set(sw.recommended) == {"pump.displacement"}
        assert sw.recommended["pump.displacement"] in set(sw.sweep["pump.displacement"])
    out = sw.write(tmp_path / "size")
    assert {"sweep.csv", "sweep_cycles.csv", "summary.csv", "manifest.json"} <= {p.name for p in out.iterdir()}
    written = pd.read_csv(out / "sweep.csv")
    assert list(written.columns) == list(sw.sweep.columns) and list(written.status) == list(sw.sweep.status)
    with pytest.raises(InputError, match="pump.displacment"):
        ec.size("dc_pump", [SHORT], grid={"pump.displacment": [16e-6]})


def test_api_names_survive_the_submodules_being_imported():
    """Importing the package's modules (as the CLI and the tests do) leaves the API functions in
    place: no submodule shares a name with an API function."""
    import importlib
    import pkgutil

    import effcompare as ec

    for m in pkgutil.walk_packages(ec.__path__, "effcompare."):
        if not m.name.startswith("effcompare.data") and not m.name.endswith("__main__"):
            importlib.import_module(m.name)
    for name in ("simulate", "compare", "size", "list_architectures", "list_cycles", "parameters", "tune", "Tuning"):
        assert callable(getattr(ec, name)) and not isinstance(getattr(ec, name), type(ec)), name


def _readme_example() -> str:
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "README.md").read_text(encoding="utf-8")
    start = text.index("```python\n") + len("```python\n")
    return text[start:text.index("```", start)]


def test_readme_example_names_the_api_as_it_is():
    """README's Python example, read without running it (its study and tuning take minutes; the
    tests above run each call): every ``ec.NAME(...)`` is a public API function whose signature
    takes those arguments, and every attribute read from its result exists on the class the
    function is annotated to return."""
    import ast
    import inspect

    from effcompare import api

    tree = ast.parse(_readme_example())
    made = {}  # variable -> the class the API call that assigned it returns
    calls = 0
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and \
                isinstance(node.func.value, ast.Name) and node.func.value.id == "ec":
            name = node.func.attr
            assert name in ec.__all__, name
            fn = getattr(ec, name)
            args = [ast.literal_eval(a) for a in node.args]
            kwargs = {k.arg: ast.literal_eval(k.value) for k in node.keywords}
            inspect.signature(fn).bind(*args, **kwargs)  # TypeError if the README's call does not fit
            calls += 1
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Call) and \
                isinstance(node.value.func, ast.Attribute) and getattr(node.value.func.value, "id", "") == "ec":
            returns = inspect.signature(getattr(ec, node.value.func.attr)).return_annotation
            assert returns is not inspect.Signature.empty, f"ec.{node.value.func.attr} has no return annotation"
            cls = getattr(api, returns) if isinstance(returns, str) else returns
            for target in node.targets:
                made[target.id] = cls
    read = 0
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in made:
            cls = made[node.value.id]
            assert hasattr(cls, node.attr) or node.attr in getattr(cls, "__dataclass_fields__", {}) or \
                node.attr in getattr(cls, "__annotations__", {}), f"{cls.__name__}.{node.attr}"
            read += 1
    assert calls >= 8 and read >= 10  # the example is still the whole tour
