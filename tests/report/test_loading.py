"""Loading a run folder (effcompare/report/loading.py) apart from rendering it: the files read
into plain data, without matplotlib; the documents written from that data alone."""

import json
import subprocess
import sys

import pandas as pd
import pytest

from effcompare.errors import InputError
from effcompare.report import loading
from tests.report.test_report import make_run


def test_loading_imports_neither_matplotlib_nor_jax(tmp_path):
    run = make_run(tmp_path / "run")
    code = ("import sys; from effcompare.report import loading; r = loading.load_run(sys.argv[1]); "
            "print(sum(f is not None for f in r.frames.values()), "
            "sorted(m for m in sys.modules if m.startswith(('matplotlib', 'jax', 'effcompare.report.'))))")
    res = subprocess.run([sys.executable, "-c", code, str(run)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "3 ['effcompare.report.loading']"


def test_run_folder_read_into_plain_data_and_rendered_from_it(tmp_path):
    run = make_run(tmp_path / "run")
    # a time series that exists but is unusable: named in problems, not among the unrecorded pairs
    (run / "timeseries" / "dc_pump__lane_change_20kmh.csv").write_text("x\n1\n")
    data = loading.load_run(run)
    pairs = [("dc_pump", "static_loading"), ("electric_ehs", "static_loading"),
             ("dc_pump", "lane_change_20kmh"), ("electric_ehs", "lane_change_20kmh")]
    assert data.pairs() == pairs  # the manifest's cycle order, the summary's architecture order
    assert data.n_variants == 2
    summary = pd.read_csv(run / "summary.csv")
    v0 = summary[(summary.architecture == "dc_pump") & (summary.cycle == "static_loading") & (summary.variant == 0)]
    assert data.rows0[pairs[0]]["shaft_energy_J"] == pytest.approx(float(v0.shaft_energy_J.iloc[0]))
    assert set(data.frames) == set(pairs)
    assert [p for p in pairs if data.timeseries(*p) is not None] == pairs[:2]
    assert "time_s" in data.timeseries(*pairs[0]).columns
    assert data.unrecorded == [("electric_ehs", "lane_change_20kmh")]
    assert len(data.problems) == 1 and "timeseries/dc_pump__lane_change_20kmh.csv" in data.problems[0]

    from effcompare.report.document import write_report

    md = write_report(data)["report_md"].read_text()
    assert data.problems[0] in md
    assert "No time series was recorded for electric_ehs on lane_change_20kmh," in md
    assert "timeseries__dc_pump__lane_change_20kmh.png" not in md


def test_public_names_and_sweep_folder_checks(tmp_path):
    import effcompare.report as report
    from effcompare.report import study

    assert report.load_run is loading.load_run and report.RunData is loading.RunData
    assert study.load_study is loading.load_study and study.StudyData is loading.StudyData
    with pytest.raises(AttributeError):
        report.no_such_name  # noqa: B018
    d = tmp_path / "size"
    d.mkdir()
    (d / "manifest.json").write_text(json.dumps({"sweep": {"axes": ["pump.displacement"]}}))
    with pytest.raises(InputError, match="no such file") as err:
        loading.load_sweep(d)
    assert "sweep.csv" in str(err.value)
    pd.DataFrame({"pump.displacement": [1e-5, 2e-5], "status": ["ok", "infeasible"]}).to_csv(d / "sweep.csv",
                                                                                             index=False)
    sd = loading.load_sweep(d)
    assert sd.manifest["sweep"]["axes"] == ["pump.displacement"] and list(sd.sweep.status) == ["ok", "infeasible"]
    (d / "manifest.json").write_text(json.dumps({"cycles": {}}))
    with pytest.raises(InputError, match="'sweep' object"):
        loading.load_sweep(d)
