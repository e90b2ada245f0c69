"""A sweep's rows computed over the batch at once (cases.summarize_batch) equal the rows that
summarize gives each variant from its own parameter set (ParamSet.with_overrides), field for field."""

from __future__ import annotations

import math
import os

import numpy as np

from effcompare import cases as study


def _equal(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def test_batch_rows_equal_one_variant_at_a_time(run_case):
    seed = int(os.environ.get("EFFCOMPARE_PROPERTY_SEED", "0") or 0)
    print(f"seed {seed}")
    rng = np.random.default_rng(seed)
    _, _, single = run_case("dc_pump", "lane_change_20kmh")  # one real run's raw result
    case = study.resolve_case("dc_pump", "lane_change_20kmh")
    n = 24
    base = case.paramset
    # swept paths: a threshold of two limits and the fuel density (a unit conversion of the row)
    swept = {
        "requirement.tracking_max": base.value("requirement.tracking_max") * rng.uniform(0.2, 2.0, n),
        "relief.cracking": base.value("relief.cracking") * rng.uniform(0.2, 1.5, n),
        "engine.fuel_density": base.value("engine.fuel_density") * rng.uniform(0.9, 1.1, n),
    }

    def batched(a, scale=None):
        a = np.asarray(a)
        b = np.repeat(a[None], n + 2, axis=0)  # two padding variants past n, as a chunk has
        if scale is not None and np.issubdtype(b.dtype, np.floating):
            b = b * scale.reshape((-1,) + (1,) * a.ndim)
        return b

    spread = np.concatenate([rng.uniform(0.5, 1.5, n), np.ones(2)])
    out = {k: (batched(v) if not isinstance(v, dict) else None) for k, v in single.items() if k != "series"}
    out["integrals"] = {k: batched(v, spread) for k, v in single["integrals"].items()}
    out["extrema"] = {k: batched(v, spread) for k, v in single["extrema"].items()}
    out["solver"] = {k: batched(v) for k, v in single["solver"].items()}
    out["finite"][3] = False  # diverged
    if "stalled" in out["solver"]:
        out["finite"][4] = False
        out["solver"]["stalled"][4] = True
    out["integrals"]["shaft"][5] *= 1.5  # the balance does not close
    out["extrema"]["engine_overload"][6] = abs(out["extrema"]["engine_overload"][6]) + 10.0  # engine overloaded
    rows = study.summarize_batch(case, out, swept, n)
    statuses = set()
    for i in range(n):
        one = base.with_overrides({k: float(v[i]) for k, v in swept.items()}, where="si")
        ref = study.summarize(study.Case(case.arch_label, case.arch, one, case.cycle), study._take(out, i))
        assert list(rows[i]) == list(ref)
        bad = {k: (rows[i][k], ref[k]) for k in ref if not _equal(rows[i][k], ref[k])}
        assert not bad, (i, bad)
        statuses.add(ref["status"])
    assert statuses == {"ok", "infeasible", "failed"}, statuses  # every branch was exercised
