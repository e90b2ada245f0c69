"""Pump loss map: loading, Toet displacement, polynomial loss fit and its jax evaluation."""

import jax

jax.config.update("jax_enable_x64", True)

import math  # noqa: E402
import types  # noqa: E402
from pathlib import Path  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from effcompare.components.loss_map import (  # noqa: E402
    eval_loss_polynomial,
    eval_losses,
    fit_loss_polynomial,
    load_loss_map,
    toet_displacement,
    toet_from_loss_map,
)
from effcompare.errors import InputError  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "architectures" / "data" / "pump_loss_map_18cc.csv"
D_NOM = 18e-6 / (2.0 * math.pi)  # 18 cm^3/rev in m^3/rad
RPM = math.pi / 30.0

# Noise levels stated in the shipped file's generator_coefficients header
# (scripts/make_loss_map.py):
# sigma_Q = 0.3 % of 27 L/min, sigma_T = 0.5 % of 28.65 N m.
SIGMA_FLOW = 0.003 * D_NOM * 1500.0 * RPM
SIGMA_TORQUE = 0.005 * D_NOM * 100e5


@pytest.fixture(scope="module")
def shipped():
    m = load_loss_map(SHIPPED)
    return m, fit_loss_polynomial(m)


def _generator():
    """The generator script as a module (executed from source: no bytecode left in scripts/)."""
    path = ROOT / "scripts" / "make_loss_map.py"
    mod = types.ModuleType("make_loss_map")
    mod.__file__ = str(path)
    exec(compile(path.read_text(encoding="utf-8"), str(path), "exec"), mod.__dict__)
    return mod


def _efficiencies(poly, beta, rpm, bar):
    w, dp, d = rpm * RPM, bar * 1e5, poly.displacement_ref_m3_rad
    q_s, t_s = eval_losses(poly, beta, w, dp)
    q_e, t_e = beta * d * w - q_s, beta * d * dp + t_s
    return float(q_e / (beta * d * w)), float(beta * d * dp / t_e), float(q_e * dp / (t_e * w))


# --------------------------------------------------------------------------------------------
# Toet method


def _toet_data(speeds_rpm, pressures_bar, sigma, seed=1):
    """Full-displacement flow: D*omega minus leakage linear in dp (with a speed-dependent part,
    which vanishes at dp = 0 as compressibility does) plus Gaussian noise of sigma [m^3/s]."""
    n, p = np.meshgrid(np.asarray(speeds_rpm) * RPM, np.asarray(pressures_bar) * 1e5, indexing="ij")
    n, p = n.ravel(), p.ravel()
    flow = D_NOM * n - 4.0e-13 * p - 5.0e-16 * n * p
    flow = flow + sigma * np.random.default_rng(seed).standard_normal(n.shape)
    return n, p, flow


def test_toet_recovers_known_displacement_within_noise():
    speeds = [800, 1000, 1250, 1500, 1800, 2200, 2600]
    pressures = [10, 25, 50, 100, 150, 200, 250]
    sigma = 0.003 * D_NOM * 1500 * RPM  # 0.3 % of the nominal flow, as the shipped map
    n, p, q = _toet_data(speeds, pressures, sigma)
    d = toet_displacement(n, p, q)
    # Standard error of the two-stage regression: each intercept has variance
    # sigma^2 (1/k + mean(p)^2 / Sxx); the slope of intercepts on speed divides that by S_ww.
    # 4 standard errors: a correct method fails this with probability < 1e-4, while using the
    # slope instead of the intercept, or the nominal flow, is off by far more.
    pp = np.asarray(pressures) * 1e5
    var_int = sigma**2 * (1 / pp.size + pp.mean() ** 2 / np.sum((pp - pp.mean()) ** 2))
    ww = np.asarray(speeds) * RPM
    se = math.sqrt(var_int / np.sum((ww - ww.mean()) ** 2))
    assert abs(d - D_NOM) < 4 * se
    # The check is meaningful: 4 se is 0.7 % of D here, while mistaking the flow at the lowest
    # pressure for the geometric flow (or the slope for the intercept) is off by > 1 %.
    assert 4 * se < 0.01 * D_NOM
    # Without the noise the method is exact for leakage linear in dp at each speed.
    n0, p0, q0 = _toet_data(speeds, pressures, 0.0)
    np.testing.assert_allclose(toet_displacement(n0, p0, q0), D_NOM, rtol=1e-10)


def test_toet_needs_five_speeds_and_five_pressures():
    n, p, q = _toet_data([800, 1200, 1800, 2600], [10, 50, 100, 150, 250], 0.0)
    with pytest.raises(InputError, match="4 distinct speeds") as err:
        toet_displacement(n, p, q)
    assert err.value.key == "speed_rpm"
    n, p, q = _toet_data([800, 1000, 1200, 1800, 2600], [10, 50, 150, 250], 0.0)
    with pytest.raises(InputError, match="4 distinct pressures") as err:
        toet_displacement(n, p, q)
    assert err.value.key == "pressure_bar"


def test_toet_on_shipped_map_is_the_nominal_displacement(shipped):
    m, _ = shipped
    # The generator's only loss not linear in dp at a given speed is the small turbulent
    # sqrt(dp) term; its straight-line fit leaves an intercept of ~0.05 % of the flow. The noise
    # (same sigma and grid as the test above) gives a standard error of 0.18 % of D: 0.8 % is
    # 4 standard errors plus that bias.
    np.testing.assert_allclose(toet_from_loss_map(m), D_NOM, rtol=8e-3)
    np.testing.assert_allclose(m.nominal_displacement_m3_rad, D_NOM, rtol=1e-12)


# --------------------------------------------------------------------------------------------
# Polynomial fit of the shipped map


def test_fit_reproduces_table_within_stated_error(shipped):
    m, poly = shipped
    q_s, t_s = eval_losses(poly, m.beta, m.speed_rad_s, m.dp_Pa)
    d = poly.displacement_ref_m3_rad
    r_flow = np.asarray(m.beta * d * m.speed_rad_s - q_s) - m.flow_m3_s
    r_torque = np.asarray(m.beta * d * m.dp_Pa + t_s) - m.torque_Nm
    # The reported statistics are those of the model as evaluated (same numbers up to rounding).
    np.testing.assert_allclose(np.sqrt(np.mean(r_flow**2)), poly.flow_rms_m3_s, rtol=1e-9)
    np.testing.assert_allclose(np.max(np.abs(r_flow)), poly.flow_max_abs_m3_s, rtol=1e-9)
    np.testing.assert_allclose(np.sqrt(np.mean(r_torque**2)), poly.torque_rms_Nm, rtol=1e-9)
    np.testing.assert_allclose(np.max(np.abs(r_torque)), poly.torque_max_abs_Nm, rtol=1e-9)
    # Noise-limited fit: a least-squares fit to Gaussian noise leaves an RMS of
    # sigma*sqrt((n - m)/n) ~ 0.97 sigma, with a sampling spread of ~4 % (1/sqrt(2n), n = 343);
    # 1.1 sigma leaves room for the small sqrt(dp) term a polynomial cannot follow exactly. A
    # wrong displacement (2 % off gives 1.7 sigma) or a too-low degree (1 gives 1.4 sigma) fails.
    assert poly.flow_rms_m3_s < 1.1 * SIGMA_FLOW
    assert poly.torque_rms_Nm < 1.1 * SIGMA_TORQUE
    # Every point within 4.5 RMS: for 343 Gaussian residuals P(any |z| > 4.5) ~ 343 * 6.8e-6.
    assert np.all(np.abs(r_flow) < 4.5 * poly.flow_rms_m3_s)
    assert np.all(np.abs(r_torque) < 4.5 * poly.torque_rms_Nm)


def test_fit_recovers_generator_physics(shipped):
    """The fitted losses agree with the noise-free generator model (an oracle, not a twin)."""
    m, poly = shipped
    gen = _generator()
    d_gen = gen.NOMINAL_DISPLACEMENT_CM3_REV * 1e-6 / (2 * math.pi)
    b, w, dp = np.meshgrid(
        np.linspace(0.05, 1.0, 12), np.linspace(800, 2600, 12) * RPM, np.linspace(10e5, 250e5, 12)
    )
    q_true, t_true = gen.pump_model(w, dp, b, d_gen)
    q_s, t_s = eval_losses(poly, b, w, dp)
    d = poly.displacement_ref_m3_rad
    # The prediction standard error of the least-squares fit is sigma*sqrt(h), h the leverage
    # x^T (A^T A)^-1 x: on this box sqrt(h) averages 0.16-0.22 and reaches 0.49 (flow, 10 terms)
    # and 0.55 (torque, 20 terms) at the corners. 2.5 sigma is > 4 standard errors everywhere
    # (the flow also carries the small sqrt(dp) term a polynomial cannot follow, < 1 sigma here);
    # dropping a physical term (the viscous torque, ~1 N m, 7 sigma) or a sign error fails.
    np.testing.assert_allclose(b * d * w - np.asarray(q_s), q_true, rtol=0, atol=2.5 * SIGMA_FLOW)
    np.testing.assert_allclose(
        b * d * dp + np.asarray(t_s), t_true, rtol=0, atol=2.5 * SIGMA_TORQUE
    )


def test_fitted_efficiencies_are_those_of_an_18cc_axial_piston_pump(shipped):
    _, poly = shipped
    _, _, eta_t = _efficiencies(poly, 1.0, 1500, 200)
    assert 0.85 <= eta_t <= 0.92  # typical total efficiency at rated point (domain notes)
    ev, eh = zip(*[_efficiencies(poly, 1.0, 1500, p)[:2] for p in (100, 150, 200, 250)], strict=True)
    # Domain notes: eta_v 0.92-0.96 and eta_hm 0.90-0.95 at full displacement and 100-250 bar.
    # A leakage linear in dp cannot span 0.96 -> 0.92 over 100 -> 250 bar (loss ratio 2 against a
    # pressure ratio 2.5), so the generator sits at 0.967 at 100 bar: the upper bound is 0.97.
    assert all(0.92 <= e <= 0.97 for e in ev)
    assert all(0.90 <= e <= 0.95 for e in eh)
    # Physics: leakage grows with pressure, friction is a smaller share at high pressure.
    assert all(np.diff(ev) < 0) and all(np.diff(eh) > 0)
    # Efficiency collapses at small displacement and low pressure: torque loss dominates.
    assert _efficiencies(poly, 0.1, 1500, 25)[2] < 0.4


def test_losses_are_non_negative_over_the_table_range(shipped):
    m, poly = shipped
    b, w, dp = np.meshgrid(
        np.linspace(m.beta.min(), 1.0, 25),
        np.linspace(m.speed_rad_s.min(), m.speed_rad_s.max(), 25),
        np.linspace(m.dp_Pa.min(), m.dp_Pa.max(), 25),
    )
    q_s, t_s = eval_losses(poly, b, w, dp)
    # Leakage and friction never feed energy into the pump (strictly > 0 over the range).
    assert float(jnp.min(q_s)) > 0.0
    assert float(jnp.min(t_s)) > 0.0


def test_flow_loss_is_exactly_zero_at_zero_pressure_difference(shipped):
    _, poly = shipped
    assert np.all(poly.coeffs_flow[poly.exponents[:, 2] == 0] == 0.0)
    b, w = np.meshgrid(np.linspace(0.0, 1.0, 11), np.linspace(0.0, 300.0, 11))
    q_s, t_s = eval_losses(poly, b, w, np.zeros_like(b))
    # Exactly zero, not approximately: every flow term carries a power of dp >= 1, and a
    # four-quadrant model needs no leakage without a pressure difference.
    np.testing.assert_array_equal(np.asarray(q_s), 0.0)
    assert float(jnp.min(t_s)) > 0.0  # the drag torque remains


# --------------------------------------------------------------------------------------------
# jax evaluation


def test_eval_under_jit_and_grad_is_finite_at_zero(shipped):
    _, poly = shipped
    e = poly.exponents

    @jax.jit
    def flow_loss(b, p):
        return eval_loss_polynomial(e, poly.coeffs_flow, b, 0.5, p)

    g_b, g_p = jax.grad(flow_loss, argnums=(0, 1))(0.0, 0.0)
    assert np.isfinite(g_b) and np.isfinite(g_p)
    # d/dp at p = 0 is the sum of the terms linear in p, at b = 0: only b^0 s^j p^1 survive.
    lin = (e[:, 2] == 1) & (e[:, 0] == 0)
    np.testing.assert_allclose(g_p, np.sum(poly.coeffs_flow[lin] * 0.5 ** e[lin, 1]), rtol=1e-12)
    g_sl = jax.grad(lambda x: eval_losses(poly, x, x * 100.0, x * 1e5)[1])(0.0)
    assert np.isfinite(g_sl)


def test_eval_broadcasts_and_vmaps_like_a_loop(shipped):
    _, poly = shipped
    b = jnp.linspace(0.0, 1.0, 4)[:, None]
    p = jnp.linspace(0.0, 1.0, 3)[None, :]
    with jax.numpy_rank_promotion("raise"):
        full = eval_loss_polynomial(poly.exponents, poly.coeffs_torque, b, 0.7, p)
        mapped = jax.vmap(
            lambda bb: eval_loss_polynomial(poly.exponents, poly.coeffs_torque, bb, 0.7, p[0])
        )(b[:, 0])
    assert full.shape == (4, 3)
    loop = [[float(eval_loss_polynomial(poly.exponents, poly.coeffs_torque, bi, 0.7, pj))
             for pj in p[0]] for bi in b[:, 0]]
    np.testing.assert_allclose(full, loop, rtol=1e-13)  # same arithmetic, rounding only
    np.testing.assert_allclose(mapped, loop, rtol=1e-13)


# --------------------------------------------------------------------------------------------
# Bad files


GOOD_HEADER = "# name: t\n# source: test\n# nominal_displacement: 18 cm^3/rev\n"


def _grid_rows(n_speeds=5, n_pressures=5):
    rows = []
    for n in np.linspace(800, 2600, n_speeds):
        for p in np.linspace(10, 250, n_pressures):
            rows.append(f"{n:g},{p:g},1,{n * 0.018:.4f},{p * 0.03:.4f}")
    return rows


COLUMN_ROW = "speed_rpm,pressure_bar,displacement_frac,flow_lpm,torque_Nm"


def _write(tmp_path, body_rows, columns=COLUMN_ROW, header=GOOD_HEADER):
    f = tmp_path / "map.csv"
    f.write_text(header + columns + "\n" + "\n".join(body_rows) + "\n", encoding="utf-8")
    return f


def test_good_small_file_loads_in_si(tmp_path):
    m = load_loss_map(_write(tmp_path, _grid_rows()))
    assert m.speed_rad_s.shape == (25,)
    np.testing.assert_allclose(m.speed_rad_s.min(), 800 * RPM, rtol=1e-12)
    np.testing.assert_allclose(m.dp_Pa.max(), 250e5, rtol=1e-12)
    np.testing.assert_allclose(m.flow_m3_s[0], 800 * 0.018 / 60e3, rtol=1e-12)
    assert m.source == "test" and m.path.endswith("map.csv")


@pytest.mark.parametrize(
    "edit, column, fragment",
    [
        (lambda r: r[:3] + ["800,10,1,abc,0.3"] + r[3:], "flow_lpm", "'abc'"),
        (lambda r: r[:3] + ["800,-5,1,14.4,0.3"] + r[3:], "pressure_bar", "-5"),
        (lambda r: r[:3] + ["0,10,1,14.4,0.3"] + r[3:], "speed_rpm", "received 0"),
        (lambda r: r[:3] + ["800,10,1.2,14.4,0.3"] + r[3:], "displacement_frac", "1.2"),
        (lambda r: r[:3] + ["800,10,0,14.4,0.3"] + r[3:], "displacement_frac", "received 0"),
        (lambda r: r[:3] + ["800,10,1,14.4,nan"] + r[3:], "torque_Nm", "'nan'"),
        (lambda r: [x for x in r if not x.startswith("2600")], "speed_rpm", "4 distinct"),
    ],
)
def test_bad_values_name_the_column(tmp_path, edit, column, fragment):
    f = _write(tmp_path, edit(_grid_rows()))
    with pytest.raises(InputError) as err:
        load_loss_map(f)
    msg = str(err.value)
    assert err.value.key == column
    assert f"'{column}'" in msg and fragment in msg and str(f) in msg


def test_bad_value_names_its_line(tmp_path):
    rows = _grid_rows()
    rows[3] = "800,-5,1,14.4,0.3"
    f = _write(tmp_path, rows)
    with pytest.raises(InputError, match="line 8"):  # 3 header lines + column row + 4th row
        load_loss_map(f)


def test_missing_column_is_named(tmp_path):
    rows = [",".join(r.split(",")[:4]) for r in _grid_rows()]
    f = _write(tmp_path, rows, columns="speed_rpm,pressure_bar,displacement_frac,flow_lpm")
    with pytest.raises(InputError, match="missing column 'torque_Nm'") as err:
        load_loss_map(f)
    assert err.value.key == "torque_Nm"


def test_missing_or_bad_nominal_displacement(tmp_path):
    with pytest.raises(InputError, match="nominal_displacement"):
        load_loss_map(_write(tmp_path, _grid_rows(), header="# source: x\n"))
    with pytest.raises(InputError, match="nominal_displacement"):
        load_loss_map(_write(tmp_path, _grid_rows(), header="# nominal_displacement: 18 bar\n"))
