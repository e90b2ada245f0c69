"""Steady-state loss map of a variable displacement pump and its polynomial loss model.

The reference study (section 3.1.1, eq. 1-5) models the pump in pumping mode as

    Q_e = beta * D * omega - Q_s(|beta|, omega, |dp|)        effective (delivered) flow
    T_e = beta * D * dp    + T_s(|beta|, omega, |dp|)        shaft torque

with Q_s and T_s polynomials fitted to a measured steady-state map and D the derived displacement
from the Toet method (eq. 5). Displacements are carried per RADIAN inside the code, D [m^3/rad],
so that the ideal flow is beta*D*omega [m^3/s] and the ideal torque beta*D*dp [N m]; files give
them per revolution.

Three layers, each usable alone:

- :func:`load_loss_map` reads and validates a CSV map into a :class:`LossMap` (SI arrays);
- :func:`toet_displacement` / :func:`toet_from_loss_map` derive the displacement;
- :func:`fit_loss_polynomial` fits :class:`LossPolynomial`; :func:`eval_loss_polynomial` (and
  :func:`eval_losses` in SI) evaluate it in ``jax.numpy`` (jit, vmap and grad safe).

The flow-loss polynomial has only terms with a power of |dp| >= 1, so the leakage is exactly zero
at zero pressure difference: with signs applied by the caller (leakage flows from the high to the
low pressure port, friction opposes motion) the model stays consistent in all four quadrants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import product
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from ..deferred import jax, jnp
from ..errors import InputError
from ..tables import parse_table
from ..units import parse_value, to_si

if TYPE_CHECKING:
    from ..arrays import Real

__all__ = [
    "LossMap",
    "LossPolynomial",
    "eval_loss_polynomial",
    "eval_losses",
    "fit_loss_polynomial",
    "load_loss_map",
    "toet_displacement",
    "toet_from_loss_map",
]

COLUMNS = ("speed_rpm", "pressure_bar", "displacement_frac", "flow_lpm", "torque_Nm")
MIN_SPEEDS = 5  # ISO 8426-1: at least 5 speeds x 5 pressures
MIN_PRESSURES = 5


@dataclass(frozen=True, eq=False)
class LossMap:
    """A steady-state pump loss map, one entry per measured point, in SI.

    Attributes
    ----------
    speed_rad_s : ndarray (n_points,) [rad/s]
        Shaft speed.
    dp_Pa : ndarray (n_points,) [Pa]
        Pressure difference across the ports (outlet minus inlet), >= 0.
    beta : ndarray (n_points,) [-]
        Displacement fraction, in (0, 1].
    flow_m3_s : ndarray (n_points,) [m^3/s]
        Effective delivered flow, pumping mode.
    torque_Nm : ndarray (n_points,) [N m]
        Shaft torque, pumping mode.
    nominal_displacement_m3_rad : float [m^3/rad]
        Nominal (catalogue) maximum displacement, per radian.
    source : str
        Where the data come from (the file's ``source`` header).
    path : str
        The file the map was read from.
    name : str
        The file's ``name`` header (empty when absent).
    """

    speed_rad_s: np.ndarray
    dp_Pa: np.ndarray
    beta: np.ndarray
    flow_m3_s: np.ndarray
    torque_Nm: np.ndarray
    nominal_displacement_m3_rad: float
    source: str
    path: str
    name: str = ""


@dataclass(frozen=True, eq=False)
class LossPolynomial:
    """Fitted polynomial loss model, in normalised variables.

    With ``b = |beta|``, ``s = |omega| / speed_ref_rad_s`` and ``p = |dp| / dp_ref_Pa``:
    ``Q_s = sum_k coeffs_flow[k] * b^i_k * s^j_k * p^l_k`` [m^3/s] and likewise ``T_s`` [N m]
    with ``coeffs_torque``, where ``(i_k, j_k, l_k) = exponents[k]``.

    Attributes
    ----------
    exponents : ndarray (n_terms, 3) of int
        Powers ``(i_beta, i_speed, i_dp)`` of each term.
    coeffs_flow : ndarray (n_terms,) [m^3/s]
        Flow-loss coefficients; zero for every term with ``i_dp == 0``.
    coeffs_torque : ndarray (n_terms,) [N m]
        Torque-loss coefficients.
    speed_ref_rad_s : float [rad/s]
        Speed normalisation (the map's largest speed).
    dp_ref_Pa : float [Pa]
        Pressure normalisation (the map's largest pressure difference).
    displacement_ref_m3_rad : float [m^3/rad]
        The displacement the losses were computed with (ideal flow ``beta*D*omega``).
    flow_rms_m3_s, flow_max_abs_m3_s : float [m^3/s]
        RMS and largest absolute residual of the flow fit over the map's points.
    torque_rms_Nm, torque_max_abs_Nm : float [N m]
        RMS and largest absolute residual of the torque fit over the map's points.
    """

    exponents: np.ndarray
    coeffs_flow: np.ndarray
    coeffs_torque: np.ndarray
    speed_ref_rad_s: float
    dp_ref_Pa: float
    displacement_ref_m3_rad: float
    flow_rms_m3_s: float
    flow_max_abs_m3_s: float
    torque_rms_Nm: float
    torque_max_abs_Nm: float


# --------------------------------------------------------------------------------------------
# Loading


def _fail(path: str, message: str, key: str | None = None) -> InputError:
    return InputError(message, file=path, key=key)


def load_loss_map(path: str | Path) -> LossMap:
    """Read and validate a steady-state loss-map CSV.

    The file starts with ``# key: value`` lines (``name``, ``source``, ``nominal_displacement``
    with a unit such as ``18 cm^3/rev``, and any others), then a header row naming the columns
    ``speed_rpm, pressure_bar, displacement_frac, flow_lpm, torque_Nm`` (any order, more allowed)
    and one row per measured point.

    Parameters
    ----------
    path : str or Path
        The CSV file.

    Returns
    -------
    LossMap
        The map in SI units.

    Raises
    ------
    InputError
        One sentence naming the file, the key or column (and line), the value received and what
        is allowed: missing file, header key or column; a value that is not a finite number; a
        non-positive speed; a negative pressure; a displacement fraction outside (0, 1]; fewer
        than 5 distinct speeds or pressures.
    """
    path = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise _fail(path, f"cannot read the loss map ({exc.strerror or exc}).") from None
    except UnicodeDecodeError:
        raise _fail(path, "is not a UTF-8 text (CSV) file.") from None

    no_rows = ("no data rows found; a loss map needs a header row naming "
               f"{', '.join(COLUMNS)} followed by one row per measured point.")
    table = parse_table(text, path, columns=COLUMNS, no_rows=no_rows)
    header, columns, col_line = table.header, table.names, table.header_line
    missing = [c for c in COLUMNS if c not in columns]
    if missing:
        raise _fail(
            path,
            f"line {col_line}: missing column '{missing[0]}' in the header row "
            f"(received columns {', '.join(repr(c) for c in columns)}; required are "
            f"{', '.join(COLUMNS)}).",
            key=missing[0],
        )
    lines_no = table.lines
    wrong = np.nonzero(table.fields != len(columns))[0]
    if wrong.size:
        k = int(wrong[0])
        raise _fail(
            path,
            f"line {lines_no[k]}: received {int(table.fields[k])} fields, but the header row on line "
            f"{col_line} names {len(columns)} columns; every row must have one value per "
            "column.",
        )
    for name in COLUMNS:
        bad = table.first_bad(name)
        if bad is None:
            continue
        if bad.kind == "number":
            raise _fail(
                path,
                f"column '{name}', line {lines_no[bad.row]}: received '{bad.text}', which is not a "
                f"number; every value must be a finite decimal number.",
                key=name,
            )
        raise _fail(
            path,
            f"column '{name}', line {lines_no[bad.row]}: received '{bad.text}'; every value must be "
            f"a finite number.",
            key=name,
        )
    if not table.rows:
        raise _fail(path, no_rows)

    speed_rpm, p_bar, frac, flow_lpm, torque = (table.values[c] for c in COLUMNS)
    _check_rows(path, "speed_rpm", speed_rpm, lines_no, speed_rpm <= 0.0, "speeds must be > 0 rpm")
    _check_rows(path, "pressure_bar", p_bar, lines_no, p_bar < 0.0, "pressures must be >= 0 bar")
    _check_rows(
        path,
        "displacement_frac",
        frac,
        lines_no,
        (frac <= 0.0) | (frac > 1.0),
        "displacement fractions must lie in (0, 1]",
    )
    for name, col, need in (
        ("speed_rpm", speed_rpm, MIN_SPEEDS),
        ("pressure_bar", p_bar, MIN_PRESSURES),
    ):
        distinct = np.unique(col)
        if distinct.size < need:
            raise _fail(
                path,
                f"column '{name}': received {distinct.size} distinct values "
                f"({', '.join(f'{v:g}' for v in distinct)}); ISO 8426-1 asks for at least {need}.",
                key=name,
            )

    key = "nominal_displacement"
    if key not in header:
        raise _fail(
            path,
            f"header key '{key}' is missing; add a line such as '# {key}: 18 cm^3/rev'.",
            key=key,
        )
    d_nom = parse_value(header[key], "m^3/rad", where=path, key=key)
    if not d_nom > 0.0:
        raise _fail(
            path, f"header key '{key}': received '{header[key]}'; it must be > 0.", key=key
        )

    return LossMap(
        speed_rad_s=speed_rpm * to_si(1.0, "rpm"),
        dp_Pa=p_bar * to_si(1.0, "bar"),
        beta=frac,
        flow_m3_s=flow_lpm * to_si(1.0, "L/min"),
        torque_Nm=torque,
        nominal_displacement_m3_rad=d_nom,
        source=header.get("source", ""),
        path=path,
        name=header.get("name", ""),
    )


def _check_rows(path, name, col, lines_no, bad, allowed):
    if np.any(bad):
        i = int(np.argmax(bad))
        raise _fail(
            path,
            f"column '{name}', line {lines_no[i]}: received {col[i]:g}; {allowed}.",
            key=name,
        )


# --------------------------------------------------------------------------------------------
# Derived displacement (Toet method)


def _line_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares ``y = a + b x``; returns (a, b)."""
    xm, ym = x.mean(), y.mean()
    sxx = np.sum((x - xm) ** 2)
    b = np.sum((x - xm) * (y - ym)) / sxx
    return float(ym - b * xm), float(b)


def toet_displacement(
    speed_rad_s: npt.ArrayLike, dp_Pa: npt.ArrayLike, flow_m3_s: npt.ArrayLike, *, file: str | None = None
) -> float:
    """Derived displacement by the Toet method (paper eq. 5).

    At each distinct speed the effective flow is regressed linearly on the pressure difference;
    the intercept is the flow at zero pressure difference. The intercepts are then regressed
    linearly on speed and the slope is the derived displacement (the intercept of that second
    line absorbs any speed-independent offset; at a single speed the result equals eq. 5).

    Parameters
    ----------
    speed_rad_s : array (n,) [rad/s]
        Shaft speed of each point.
    dp_Pa : array (n,) [Pa]
        Pressure difference of each point.
    flow_m3_s : array (n,) [m^3/s]
        Effective flow of each point, all at the same (full) displacement.
    file : str, optional
        Named in error messages.

    Returns
    -------
    float [m^3/rad]
        Derived displacement.

    Raises
    ------
    InputError
        Fewer than 5 distinct speeds, or fewer than 5 distinct pressures at some speed.
    """
    speed = np.asarray(speed_rad_s, dtype=float).ravel()
    dp = np.asarray(dp_Pa, dtype=float).ravel()
    flow = np.asarray(flow_m3_s, dtype=float).ravel()
    if not (speed.shape == dp.shape == flow.shape):
        raise ValueError(
            f"speed, dp and flow must have one value per point; got sizes "
            f"{speed.size}, {dp.size}, {flow.size}"
        )
    speeds = np.unique(speed)
    if speeds.size < MIN_SPEEDS:
        raise InputError(
            f"Toet method: received {speeds.size} distinct speeds "
            f"({', '.join(f'{v * 30 / math.pi:.0f}' for v in speeds)} rpm); it needs at least "
            f"{MIN_SPEEDS} (ISO 8426-1).",
            file=file,
            key="speed_rpm",
        )
    intercepts = np.empty(speeds.size)
    for k, n in enumerate(speeds):
        at = speed == n
        if np.unique(dp[at]).size < MIN_PRESSURES:
            raise InputError(
                f"Toet method: at {n * 30 / math.pi:.0f} rpm received "
                f"{np.unique(dp[at]).size} distinct pressures; it needs at least "
                f"{MIN_PRESSURES} at each speed (ISO 8426-1).",
                file=file,
                key="pressure_bar",
            )
        intercepts[k], _ = _line_fit(dp[at], flow[at])
    _, slope = _line_fit(speeds, intercepts)
    return slope


def toet_from_loss_map(loss_map: LossMap) -> float:
    """Toet derived displacement from the full-displacement rows of a map.

    Parameters
    ----------
    loss_map : LossMap
        The map; only rows with ``beta == max(beta)`` are used.

    Returns
    -------
    float [m^3/rad]
        Derived displacement at ``beta = 1``: the Toet result divided by ``max(beta)``.
    """
    b_max = float(np.max(loss_map.beta))
    full = loss_map.beta == b_max
    d = toet_displacement(
        loss_map.speed_rad_s[full],
        loss_map.dp_Pa[full],
        loss_map.flow_m3_s[full],
        file=loss_map.path,
    )
    return d / b_max


# --------------------------------------------------------------------------------------------
# Polynomial fit and evaluation


def _exponents(degree: int) -> np.ndarray:
    rows = [e for e in product(range(degree + 1), repeat=3) if sum(e) <= degree]
    rows.sort(key=lambda e: (sum(e), e))
    return np.asarray(rows, dtype=int)


def _design(exponents: np.ndarray, b, s, p) -> np.ndarray:
    return np.stack([b**i * s**j * p**k for i, j, k in exponents], axis=-1)


def fit_loss_polynomial(
    loss_map: LossMap, displacement_m3_rad: float | None = None, degree: int = 3
) -> LossPolynomial:
    """Least-squares fit of the flow- and torque-loss polynomials (paper eq. 2 and 4).

    The losses are ``Q_s = beta*D*omega - Q_e`` [m^3/s] and ``T_s = T_e - beta*D*dp`` [N m].
    Both are fitted as polynomials of total degree <= ``degree`` in ``|beta|``,
    ``omega/omega_ref`` and ``|dp|/dp_ref`` (each in [0, 1], which keeps the least-squares problem
    well conditioned); the flow loss uses only terms with a power of ``|dp|`` >= 1.

    Parameters
    ----------
    loss_map : LossMap
        The measured map.
    displacement_m3_rad : float, optional [m^3/rad]
        Displacement for the ideal flow and torque; default the Toet derived displacement.
    degree : int
        Total polynomial degree (the paper uses 3).

    Returns
    -------
    LossPolynomial
        Coefficients, normalisation and the fit's RMS and largest residuals.
    """
    if not isinstance(degree, (int, np.integer)) or degree < 1:
        raise ValueError(f"degree must be an integer >= 1; got {degree!r}")
    if displacement_m3_rad is None:
        displacement_m3_rad = toet_from_loss_map(loss_map)
    d = float(displacement_m3_rad)
    if not (math.isfinite(d) and d > 0.0):
        raise ValueError(f"displacement_m3_rad must be finite and > 0; got {d!r}")

    beta, speed, dp = loss_map.beta, loss_map.speed_rad_s, loss_map.dp_Pa
    q_s = beta * d * speed - loss_map.flow_m3_s
    t_s = loss_map.torque_Nm - beta * d * dp

    speed_ref = float(np.max(np.abs(speed)))
    dp_ref = float(np.max(np.abs(dp)))
    exps = _exponents(int(degree))
    a = _design(exps, np.abs(beta), np.abs(speed) / speed_ref, np.abs(dp) / dp_ref)

    flow_terms = exps[:, 2] >= 1
    coeffs_flow = np.zeros(len(exps))
    coeffs_flow[flow_terms] = np.linalg.lstsq(a[:, flow_terms], q_s, rcond=None)[0]
    coeffs_torque = np.linalg.lstsq(a, t_s, rcond=None)[0]

    r_flow = a @ coeffs_flow - q_s
    r_torque = a @ coeffs_torque - t_s
    return LossPolynomial(
        exponents=exps,
        coeffs_flow=coeffs_flow,
        coeffs_torque=coeffs_torque,
        speed_ref_rad_s=speed_ref,
        dp_ref_Pa=dp_ref,
        displacement_ref_m3_rad=d,
        flow_rms_m3_s=float(np.sqrt(np.mean(r_flow**2))),
        flow_max_abs_m3_s=float(np.max(np.abs(r_flow))),
        torque_rms_Nm=float(np.sqrt(np.mean(r_torque**2))),
        torque_max_abs_Nm=float(np.max(np.abs(r_torque))),
    )


def eval_loss_polynomial(
    exponents: np.ndarray, coeffs: jax.Array | np.ndarray, beta_abs: Real, speed_hat: Real, dp_hat: Real
) -> jax.Array:
    """Evaluate ``sum_k coeffs[k] * beta_abs^i_k * speed_hat^j_k * dp_hat^l_k``.

    Integer powers by ``lax.integer_pow`` (a power of 0 is a constant 1), so the value and its
    gradient are finite at 0. Works under ``jit``, ``vmap`` and ``grad``.

    Parameters
    ----------
    exponents : ndarray (n_terms, 3) of int
        Concrete (not traced) integer powers; the loop over terms unrolls at trace time.
    coeffs : array (n_terms,)
        Coefficients (may be traced); the result has their unit.
    beta_abs, speed_hat, dp_hat : array, broadcastable [-]
        ``|beta|``, ``|omega|/speed_ref`` and ``|dp|/dp_ref``; the caller takes the magnitudes.

    Returns
    -------
    jax.Array
        The polynomial, with the broadcast shape of the three variables.
    """
    exps = np.asarray(exponents, dtype=int)
    coeffs = jnp.asarray(coeffs)
    b, s, p = jnp.broadcast_arrays(
        *(jnp.asarray(x, dtype=jnp.result_type(float)) for x in (beta_abs, speed_hat, dp_hat))
    )
    out = jnp.zeros_like(b) * coeffs[0]
    for k, (i, j, m) in enumerate(exps.tolist()):
        term = coeffs[k] * jnp.ones_like(b)
        for x, e in ((b, i), (s, j), (p, m)):
            if e:
                term = term * jax.lax.integer_pow(x, e)
        out = out + term
    return out


def eval_losses(
    poly: LossPolynomial, beta: Real, speed_rad_s: Real, dp_Pa: Real
) -> tuple[jax.Array, jax.Array]:
    """Flow loss and torque loss magnitudes of a fitted model, in SI.

    Parameters
    ----------
    poly : LossPolynomial
        The fitted model.
    beta : array [-]
        Displacement fraction (its magnitude is used).
    speed_rad_s : array [rad/s]
        Shaft speed (its magnitude is used).
    dp_Pa : array [Pa]
        Pressure difference across the ports (its magnitude is used).

    Returns
    -------
    q_s : jax.Array [m^3/s]
        Volumetric loss, pumping mode ``Q_e = beta*D*omega - q_s``; exactly 0 at ``dp = 0``.
    t_s : jax.Array [N m]
        Torque loss, pumping mode ``T_e = beta*D*dp + t_s``.

    Notes
    -----
    The polynomial is valid over the fitted map's range; outside it (e.g. above its largest
    speed or pressure) it extrapolates. The signs for motoring or reversed flow are the caller's.
    """
    b = jnp.abs(beta)
    s = jnp.abs(speed_rad_s) / poly.speed_ref_rad_s
    p = jnp.abs(dp_Pa) / poly.dp_ref_Pa
    q_s = eval_loss_polynomial(poly.exponents, poly.coeffs_flow, b, s, p)
    t_s = eval_loss_polynomial(poly.exponents, poly.coeffs_torque, b, s, p)
    return q_s, t_s
