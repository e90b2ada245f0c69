"""cases.csv_text writes what pandas' ``to_csv(index=False, float_format="%.10g")`` writes, byte for
byte, on generated frames (seeded: EFFCOMPARE_CSV_SEED repeats a run), including the cells where
the two could part: NaN, infinities, negative zero, float32, integers, bools, one column, text
and names the csv format quotes."""

import os

import numpy as np
import pandas as pd
import pytest

from effcompare.cases import csv_text

SEED = int(os.environ.get("EFFCOMPARE_CSV_SEED", np.random.SeedSequence().entropy % 2**32))


def _pandas(frame: pd.DataFrame) -> str:
    return frame.to_csv(index=False, float_format="%.10g")


def _column(rng: np.random.Generator, kind: str, n: int) -> np.ndarray:
    if kind == "int":
        return rng.integers(-(10**12), 10**12, n)
    if kind == "bool":
        return rng.random(n) < 0.5
    scale = 10.0 ** rng.integers(-30, 30, n)
    x = rng.standard_normal(n) * scale
    special = rng.random(n)
    x[special < 0.05] = np.nan
    x[(special >= 0.05) & (special < 0.07)] = np.inf
    x[(special >= 0.07) & (special < 0.09)] = -np.inf
    x[(special >= 0.09) & (special < 0.11)] = -0.0
    x[(special >= 0.11) & (special < 0.13)] = np.round(x[(special >= 0.11) & (special < 0.13)])
    return x.astype(np.float32) if kind == "float32" else x


def test_generated_numeric_frames_match_pandas():
    rng = np.random.default_rng(SEED)
    print(f"seed {SEED} (EFFCOMPARE_CSV_SEED={SEED} repeats it)")
    for k in range(60):
        n_rows = int(rng.integers(0, 300))
        n_cols = int(rng.integers(1, 8))
        kinds = rng.choice(["float", "float", "float32", "int", "bool"], n_cols)
        frame = pd.DataFrame({f"c{j}_{kind}": _column(rng, kind, n_rows) for j, kind in enumerate(kinds)})
        assert csv_text(frame) == _pandas(frame), f"case {k} (seed {SEED}): columns {list(frame.columns)}"


@pytest.mark.parametrize(
    "frame",
    [
        pd.DataFrame({"a": [np.nan, 1.0]}),  # one column: pandas quotes the empty cell
        pd.DataFrame({"a b": [1.0, 2.0], "c": [3.0, 4.0]}),  # a name with a space
        pd.DataFrame({"a,b": [1.0], "c": [2.0]}),  # a name the csv format quotes
        pd.DataFrame({"status": ["ok", "infeasible"], "reason": ["", "peak 1,2 bar"], "x": [1.5, np.nan]}),
        pd.DataFrame({"a": pd.array([1, None], dtype="Int64"), "b": [1.0, 2.0]}),  # a pandas extension dtype
        pd.DataFrame({"a": [1.0, 2.0], "b": [1.0 + 2j, 3.0]}),  # complex: not a kind the fast path takes
        pd.DataFrame({"time_s": np.linspace(0.0, 8.0, 801), "articulation_deg": np.sin(np.linspace(0.0, 8.0, 801))}),
    ],
)
def test_frames_off_the_fast_path_and_on_it_match_pandas(frame):
    assert csv_text(frame) == _pandas(frame)
