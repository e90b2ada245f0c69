"""Engine fuel model shared by every architecture.

Two models, chosen by the parameter ``engine.model`` (a ``{choice}``; default ``bsfc_map``):

``bsfc_map``
    A brake-specific fuel consumption map over engine speed x brake torque, read from the CSV
    file parameter ``engine.bsfc_map`` (columns ``engine_speed_rpm, torque_Nm,
    bsfc_g_per_kWh``; every speed with every torque: a rectilinear grid, torques > 0).
    At load it is turned into a table of fuel rate = BSFC * P (P = T * omega) on the same grid,
    and a column at zero torque is added: the fuel at zero brake torque (friction, pumping:
    at low idle, the idle fuel) is the map's two lowest torque rows extrapolated linearly to
    zero (the map's own Willans line at each speed). Inside jit the fuel rate is interpolated
    bilinearly in (speed, torque) with ``jnp`` (pure, vmap- and grad-safe), so at the map's
    points the fuel rate equals BSFC * P exactly and between two torque rows it is linear in
    torque (a constant marginal BSFC per cell). Outside the grid: speed is held at the edge
    rows (no extrapolation in speed); torque above the top row is extrapolated linearly along
    the top cell (only reached in overload, which is reported, see below); brake torque below
    zero (the load drives the engine) burns the zero-torque fuel: a floor at the
    motoring/idle fuel (overrun fuel cut-off is not modelled). The ramp to that floor is
    rounded over 0.5 N m (C1, exactly the map at and above 0.5 N m).

``willans``
    Fuel rate [g/s] = f0(n) + P_b / (eta_marg * LHV) for brake power P_b >= 0,
    f0(n) = T_f * omega / (eta_marg * LHV) the fuel that overcomes the engine's own friction
    and pumping (a friction torque T_f, constant over speed), so idle fuel at 800 rpm is
    f0(800 rpm). Brake power below zero burns f0 only.

Both report the engine's torque limit: the full-load curve (file parameter
``engine.full_load``, columns ``engine_speed_rpm, full_load_torque_Nm``, linear between rows,
held at the ends). ``overload`` = base torque + steering torque (shaft power / engine speed)
minus the full-load torque at the cycle's engine speed: positive means the engine cannot
deliver the cycle's base load plus steering. The simulator tracks its running maximum and the
first time it is positive; the summary reports ``engine_overload_Nm`` and status
``infeasible``: it is never clipped silently.

Fuel due to steering = fuel(base load + steering) - fuel(base load) at the cycle's engine
speed and base torque: the marginal fuel that a comparison needs.

Engine speed: ``engine.governor`` (a ``{choice}``)

``prescribed``
    The cycle's ``engine_speed_rpm`` is the engine's speed, whatever the load: it drives every
    engine-mounted pump and the alternator, the fuel is read at it, and a load above the
    full-load torque is the ``overload`` above (infeasible, ``engine_overload_Nm``).

``governed`` (the default of the shipped vehicle file)
    Engine speed omega is a state of the simulation, with the rotating inertia J
    (``engine.inertia``: crank, flywheel, the pump drive reflected to it):
    J d(omega)/dt = T_e - T_base - P_shaft / omega. The cycle's speed omega_s is the set point
    of a proportional (droop) all-speed governor: it asks for the brake torque
    T_dem = T_ref + K (omega_s - omega), K = T_fl(omega_s) / (delta omega_s), so that from the
    reference load T_ref to the full-load torque at the set point the speed falls by the droop
    delta (``engine.governor_droop``, a share of the set point). The engine delivers T_dem
    limited by its full-load curve at the actual speed (above: the engine lugs down, the speed
    falls further) and by the motoring torque ``engine.friction_torque`` below (fuel cut to the
    floor: the load drives the engine). ``engine.governor_reference`` sets T_ref: ``base_load``
    (T_ref = the cycle's base torque: the cycle's speed is what the engine runs at under its
    base load alone, as a log of the machine measures it, and the steering's own torque droops
    it further) or ``no_load`` (T_ref = 0: the cycle's speed is the governor's no-load speed,
    and the base load droops it too). In steady state below full load the speed is
    omega = omega_s - (T_load - T_ref) / K (:func:`steady_speed`). Pumps and the alternator run
    at the actual speed (the architectures read it as ``Inputs.engine_speed``), so a heavier
    steering load lowers the flow it gets. The fuel comes from the map at the actual speed and
    brake torque T_e; fuel due to steering is that less the fuel of the same engine without the
    steering load, at its speed under the base load alone and the base torque plus
    J d(omega_s)/dt (:meth:`Engine.free_operating_point`): over a cycle, the machine's fuel with
    the steering less the machine's fuel without it. The run is infeasible
    for the engine only when the speed droops more than ``engine.droop_max`` below the set
    point (limits.ENGINE_DROOP: how far and first when); the torque the load asks beyond the
    full-load curve is still reported (``engine_overload_Nm``), it is no limit there. The
    governor's actuator (rack, flyweights) is taken as fast against the engine's own time
    constant J delta omega_s / T_fl (about 50 ms at the defaults): an assumption.
    Energy: brake work = base-load work + steering shaft energy + change of the engine's kinetic
    energy J omega^2 / 2 (docs/energy-accounting.md), checked per run.

The default map (architectures/data/engine_bsfc_map_55kw.csv) is SYNTHETIC: an assumption
shaped like published maps of 50-60 kW turbo-diesels, anchored to the Kubota V3307-DI-T figures
in the domain notes. It is written by :func:`write_default_engine_files`
(``python -m effcompare.engine``); see :func:`synthetic_fuel_rate` for the formula and which of
its numbers are assumptions. Defaults in architectures/vehicle_compact_loader.toml.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
import numpy.typing as npt

from .components.smooth import spos
from .errors import InputError, require_columns
from .params import file_digest
from .tables import parse_table

if TYPE_CHECKING:
    from .arrays import Real
    from .params import ParamSet
    from .paramtree import ParamTree

MODELS = ("bsfc_map", "willans")
GOVERNORS = ("governed", "prescribed")
GOVERNOR_REFERENCES = ("base_load", "no_load")
TORQUE_ROUNDING = 0.5  # [N m] the governed torque's limits (full load, motoring) are rounded over this
MIN_SPEED = 1.0  # [rad/s] the steering torque P / omega is taken at no less than this (a stalled engine)
STALL_SPEED = 100.0 * math.pi / 30.0  # [rad/s] below this the deceleration fades out (a stalled engine stops
# falling near 100 rpm instead of turning backwards; such a run is far past any droop limit)
FLOOR_WIDTH = 0.5  # [N m] rounding of the ramp to the zero-torque (motoring/idle) floor
BSFC_BOUNDS = (100.0, 5000.0)  # [g/kWh] plausible for a map point (light load reaches 1000+)
RPM = math.pi / 30.0


# ------------------------------------------------------------------------------ Willans line
def fuel_rate(omega: Real, brake_power: Real, p: ParamTree) -> jax.Array:
    """Willans line: fuel mass rate [kg/s] at engine speed ``omega`` [rad/s] and brake power [W]."""
    e = p.engine
    denom = e.marginal_efficiency * e.lower_heating_value
    return (e.friction_torque * omega + spos(brake_power, 50.0)) / denom


def steering_fuel_rates(
    omega: Real, base_torque: Real, steering_power: Real, p: ParamTree, engine: Engine | None = None
) -> tuple[jax.Array, jax.Array]:
    """(fuel due to steering, fuel of the whole machine) [kg/s] (Willans line when no engine)."""
    if engine is not None:
        return engine.steering_fuel_rates(omega, base_torque, steering_power, p)
    base_power = base_torque * omega
    with_steering = fuel_rate(omega, base_power + steering_power, p)
    return with_steering - fuel_rate(omega, base_power, p), with_steering


def _ramp(x, w):
    """max(x, 0) rounded over |x| < w (C1 quadratic blend): exactly x for x >= w, 0 for x <= -w."""
    inner = (x + w) ** 2 / (4.0 * w)
    return jnp.where(x >= w, x, jnp.where(x <= -w, 0.0, inner))


# ------------------------------------------------------------------------------ data files
def _read_table(path: Path, required: tuple[str, ...], what: str) -> tuple[dict[str, str], dict[str, np.ndarray]]:
    """A CSV with ``# key: value`` header lines: (header, {column: float array})."""
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{what} file does not exist", file=where) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the {what} file ({exc})", file=where) from None
    table = parse_table(text, where, columns=required,
                        no_rows=f"has no rows (expected a header row with {', '.join(required)})")
    require_columns(table.names, required, where)
    table.check_fields()
    return table.header, {c: table.numbers(c) for c in required}


@dataclasses.dataclass(frozen=True, eq=False)
class BsfcMap:
    """A BSFC map as a fuel-rate table in SI.

    speed : (n,) [rad/s], increasing; torque : (m + 1,) [N m], increasing, torque[0] = 0 (added);
    fuel : (n, m + 1) [kg/s], fuel[:, 0] the zero-torque (friction/idle) fuel;
    bsfc : (n, m) [g/kWh] as read (at torque[1:]).
    """

    speed: np.ndarray
    torque: np.ndarray
    fuel: np.ndarray
    bsfc: np.ndarray
    path: str
    source: str
    header: dict

    def no_load_fuel(self) -> np.ndarray:
        """Fuel rate at zero brake torque per speed row [kg/s]."""
        return self.fuel[:, 0]


def load_bsfc_map(path: str | Path) -> BsfcMap:
    """Read and validate a BSFC map CSV (see the module docstring for the format)."""
    path = Path(path)
    where = str(path)
    header, d = _read_table(path, ("engine_speed_rpm", "torque_Nm", "bsfc_g_per_kWh"), "BSFC map")
    n_rpm, t_nm, b = d["engine_speed_rpm"], d["torque_Nm"], d["bsfc_g_per_kWh"]
    speeds = np.unique(n_rpm)
    torques = np.unique(t_nm)
    if speeds.size < 2 or torques.size < 2:
        raise InputError(
            f"needs at least 2 distinct engine speeds and 2 torques (found {speeds.size} and {torques.size})",
            file=where,
        )
    if speeds[0] <= 0:
        raise InputError(
            f"column 'engine_speed_rpm': value {speeds[0]:g} is not allowed, speeds must be > 0",
            file=where,
            key="engine_speed_rpm",
        )
    if torques[0] <= 0:
        raise InputError(
            f"column 'torque_Nm': value {torques[0]:g} is not allowed, map torques must be > 0 "
            "(the zero-torque fuel is extrapolated from the two lowest rows)",
            file=where,
            key="torque_Nm",
        )
    lo, hi = BSFC_BOUNDS
    bad = np.nonzero((b < lo) | (b > hi))[0]
    if bad.size:
        k = int(bad[0])
        raise InputError(
            f"column 'bsfc_g_per_kWh': value {b[k]:g} at data row {k + 1} is outside the plausible range "
            f"{lo:g} to {hi:g} g/kWh",
            file=where,
            key="bsfc_g_per_kWh",
        )
    grid = np.full((speeds.size, torques.size), np.nan)
    si = np.searchsorted(speeds, n_rpm)
    ti = np.searchsorted(torques, t_nm)
    for k, (i, j) in enumerate(zip(si, ti, strict=False)):
        if not np.isnan(grid[i, j]):
            raise InputError(
                f"data row {k + 1}: the point {n_rpm[k]:g} rpm, {t_nm[k]:g} N m appears twice",
                file=where,
                key=f"row {k + 1}",
            )
        grid[i, j] = b[k]
    missing = np.argwhere(np.isnan(grid))
    if missing.size:
        i, j = missing[0]
        raise InputError(
            f"the point {speeds[i]:g} rpm, {torques[j]:g} N m is missing: the map must give every speed with every "
            f"torque ({speeds.size} x {torques.size} points, found {len(b)})",
            file=where,
        )
    omega = speeds * RPM
    fuel = grid / 3.6e9 * torques[None, :] * omega[:, None]  # [g/kWh] * [W] -> kg/s
    slope = (fuel[:, 1] - fuel[:, 0]) / (torques[1] - torques[0])
    f0 = fuel[:, 0] - slope * torques[0]
    if np.any(f0 <= 0):
        i = int(np.nonzero(f0 <= 0)[0][0])
        raise InputError(
            f"at {speeds[i]:g} rpm the two lowest torque rows extrapolate to a fuel rate of {f0[i] * 3.6e6:.4g} g/h "
            "at zero torque, which must be > 0 (check the light-load BSFC values)",
            file=where,
            key="bsfc_g_per_kWh",
        )
    return BsfcMap(
        speed=omega,
        torque=np.concatenate([[0.0], torques]),
        fuel=np.concatenate([f0[:, None], fuel], axis=1),
        bsfc=grid,
        path=where,
        source=header.get("source", ""),
        header=header,
    )


@dataclasses.dataclass(frozen=True, eq=False)
class FullLoadCurve:
    speed: np.ndarray  # [rad/s], increasing
    torque: np.ndarray  # [N m]
    path: str
    source: str


def load_full_load_curve(path: str | Path) -> FullLoadCurve:
    path = Path(path)
    where = str(path)
    header, d = _read_table(path, ("engine_speed_rpm", "full_load_torque_Nm"), "full-load curve")
    n, t = d["engine_speed_rpm"], d["full_load_torque_Nm"]
    if n.size < 2:
        raise InputError("needs at least two rows", file=where)
    bad = np.nonzero(np.diff(n) <= 0)[0]
    if bad.size:
        k = int(bad[0])
        raise InputError(
            f"column 'engine_speed_rpm': value {n[k + 1]:g} at data row {k + 2} does not increase after {n[k]:g}",
            file=where,
            key="engine_speed_rpm",
        )
    if np.any(t < 0):
        k = int(np.nonzero(t < 0)[0][0])
        raise InputError(
            f"column 'full_load_torque_Nm': value {t[k]:g} at data row {k + 1} is negative",
            file=where,
            key="full_load_torque_Nm",
        )
    return FullLoadCurve(n * RPM, t, where, header.get("source", ""))


# ------------------------------------------------------------------------------ the model
class Engine:
    """The engine of one parameter set: static under jit (hash by identity), data as constants."""

    def __init__(
        self,
        model: str,
        bsfc_map: BsfcMap | None = None,
        full_load: FullLoadCurve | None = None,
        governor: str = "prescribed",
        reference: str = "base_load",
    ):
        if governor not in GOVERNORS:
            raise InputError(
                f"key 'engine.governor': value '{governor}' is not one of {', '.join(GOVERNORS)}",
                key="engine.governor",
            )
        if reference not in GOVERNOR_REFERENCES:
            raise InputError(
                f"key 'engine.governor_reference': value '{reference}' is not one of "
                f"{', '.join(GOVERNOR_REFERENCES)}",
                key="engine.governor_reference",
            )
        if governor == "governed" and full_load is None:
            raise InputError(
                "key 'engine.full_load': engine.governor is 'governed' but no full-load curve is given "
                "(the governor's droop and torque limit are read from it)",
                key="engine.full_load",
            )
        self.governor = governor
        self.reference = reference
        if model not in MODELS:
            raise InputError(
                f"key 'engine.model': value '{model}' is not one of {', '.join(MODELS)}", key="engine.model"
            )
        if model == "bsfc_map" and bsfc_map is None:
            raise InputError(
                "key 'engine.bsfc_map': engine.model is 'bsfc_map' but no map file is given", key="engine.bsfc_map"
            )
        self.model = model
        self.map = bsfc_map
        self.full_load = full_load

    # fuel -------------------------------------------------------------------------
    def map_fuel(self, omega: Real, torque: Real) -> jax.Array:
        """Bilinear fuel rate [kg/s] from the map at ``omega`` [rad/s], brake torque [N m] (>= 0)."""
        m = self.map
        assert m is not None, "map_fuel needs the BSFC map (engine.model = bsfc_map)"
        s = jnp.asarray(m.speed)
        tq = jnp.asarray(m.torque)
        f = jnp.asarray(m.fuel)
        w = jnp.clip(omega, s[0], s[-1])
        i = jnp.clip(jnp.searchsorted(s, w, side="right") - 1, 0, s.shape[0] - 2)
        a = (w - s[i]) / (s[i + 1] - s[i])
        j = jnp.clip(jnp.searchsorted(tq, torque, side="right") - 1, 0, tq.shape[0] - 2)
        b = (torque - tq[j]) / (tq[j + 1] - tq[j])  # unclipped above the top row: linear extrapolation
        lo = f[i, j] + b * (f[i, j + 1] - f[i, j])
        hi = f[i + 1, j] + b * (f[i + 1, j + 1] - f[i + 1, j])
        return lo + a * (hi - lo)

    def fuel_rate(self, omega: Real, brake_power: Real, p: ParamTree) -> jax.Array:
        """Fuel mass rate [kg/s] at engine speed [rad/s] and brake power [W], times the traced
        ``engine.bsfc_scale`` where the parameter set has it (the uncertainty of a synthetic map)."""
        scale = p["engine.bsfc_scale"] if "engine.bsfc_scale" in p else 1.0
        if self.model == "willans":
            return scale * fuel_rate(omega, brake_power, p)
        torque = brake_power / omega
        return scale * self.map_fuel(omega, _ramp(torque, FLOOR_WIDTH))

    def steering_fuel_rates(
        self, omega: Real, base_torque: Real, steering_power: Real, p: ParamTree
    ) -> tuple[jax.Array, jax.Array]:
        """(fuel due to steering, fuel of the whole machine) [kg/s]."""
        base_power = base_torque * omega
        with_steering = self.fuel_rate(omega, base_power + steering_power, p)
        return with_steering - self.fuel_rate(omega, base_power, p), with_steering

    # torque limit ------------------------------------------------------------------
    def full_load_torque(self, omega: Real) -> jax.Array:
        """Full-load torque [N m] at ``omega`` (inf where no curve is given)."""
        if self.full_load is None:
            return jnp.full_like(jnp.asarray(omega, dtype=float), jnp.inf)
        return jnp.interp(omega, jnp.asarray(self.full_load.speed), jnp.asarray(self.full_load.torque))

    def overload(self, omega: Real, base_torque: Real, steering_power: Real) -> jax.Array:
        """Base + steering torque above the full-load torque [N m] (> 0: the engine cannot deliver it)."""
        return base_torque + steering_power / omega - self.full_load_torque(omega)

    # governed speed ----------------------------------------------------------------
    @property
    def governed(self) -> bool:
        return self.governor == "governed"

    def governor_gain(self, omega_set: Real, p: ParamTree) -> jax.Array:
        """K [N m s/rad]: the governor's torque per unit speed error, T_fl(omega_s) / (delta omega_s)."""
        return self.full_load_torque(omega_set) / (p.engine.governor_droop * omega_set)

    def reference_torque(self, base_torque: Real) -> Real:
        """The load at which the governor holds the set point exactly [N m] (governor_reference)."""
        return base_torque if self.reference == "base_load" else jnp.zeros_like(base_torque)

    def demand_torque(self, omega: Real, omega_set: Real, base_torque: Real, p: ParamTree) -> jax.Array:
        """The brake torque the governor asks for [N m] (before the engine's limits)."""
        return self.reference_torque(base_torque) + self.governor_gain(omega_set, p) * (omega_set - omega)

    def brake_torque(self, omega: Real, omega_set: Real, base_torque: Real, p: ParamTree) -> jax.Array:
        """The engine's brake torque [N m]: the governor's demand within [-friction, full load].

        Both limits are rounded over ``TORQUE_ROUNDING`` (C1; exactly the demand or the limit
        farther than that from the corner), so that the Jacobian the integrator uses is continuous."""
        demand = self.demand_torque(omega, omega_set, base_torque, p)
        full = self.full_load_torque(omega)
        below_full = demand - _ramp(demand - full, TORQUE_ROUNDING)  # min(demand, full)
        motoring = -p.engine.friction_torque
        return motoring + _ramp(below_full - motoring, TORQUE_ROUNDING)  # max(., motoring)

    def speed_derivative(
        self, omega: Real, omega_set: Real, base_torque: Real, steering_power: Real, p: ParamTree
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(d omega / dt [rad/s^2], brake torque [N m], steering torque [N m]) of the governed engine."""
        brake = self.brake_torque(omega, omega_set, base_torque, p)
        steer = steering_power / jnp.maximum(omega, MIN_SPEED)
        accel = (brake - base_torque - steer) / p.engine.inertia
        return self.stall_faded(accel, omega), brake, steer

    @staticmethod
    def stall_faded(accel: Real, omega: Real) -> jax.Array:
        """The acceleration with a deceleration faded out below ``STALL_SPEED`` (continuous: both
        sides are 0 where ``accel`` is). The energy the fade holds back, J omega (accel - faded),
        is booked as the stall's (the ``engine_stall`` rate); it is 0 above the stall speed."""
        fade = jnp.clip(omega / STALL_SPEED, 0.0, 1.0)
        return jnp.where(accel < 0.0, accel * fade, accel)

    def initial_speed(self, omega_set: Real, base_torque: Real, p: ParamTree) -> jax.Array:
        """The steady speed at the cycle's first row with no steering load [rad/s] (below full load)."""
        return steady_speed(self, omega_set, base_torque, 0.0, p)

    def free_operating_point(
        self, omega_set: Real, set_rate: Real, base_torque: Real, p: ParamTree
    ) -> tuple[jax.Array, jax.Array]:
        """(speed [rad/s], brake torque [N m]) of the same engine without the steering load: the
        steady speed under the base load alone (the set point with the ``base_load`` reference)
        and the base torque plus the torque that follows the set point's rate, J d(omega_s)/dt
        (``set_rate``: lookup.table_rate of the cycle's engine speed)."""
        return self.initial_speed(omega_set, base_torque, p), base_torque + p.engine.inertia * set_rate

    def governed_fuel_rates(
        self, omega: Real, brake_torque: Real, omega_free: Real, torque_free: Real, p: ParamTree
    ) -> tuple[jax.Array, jax.Array]:
        """(fuel due to steering, fuel of the whole machine) [kg/s]: the machine's fuel at the actual
        operating point, fuel(omega, T_e), less the fuel of the engine without the steering load
        at its own operating point (``free_operating_point``), so that over a cycle the steering's
        fuel is the machine's fuel with the steering less the machine's fuel without it."""
        machine = self.fuel_rate(omega, brake_torque * omega, p)
        return machine - self.fuel_rate(omega_free, torque_free * omega_free, p), machine

    __hash__ = object.__hash__
    __eq__ = object.__eq__


def steady_speed(
    engine: Engine, omega_set: Real, base_torque: Real, steering_torque: Real, p: ParamTree
) -> jax.Array:
    """The governed engine's steady speed under a constant base and steering torque [rad/s],
    below full load: the speed at which the governor's demand (``Engine.demand_torque``) equals
    the load, omega_s - (T_base + T_steer - T_ref) / K. With the ``base_load`` reference the
    droop is delta T_steer / T_fl(omega_s) of the set point."""
    base = jnp.asarray(base_torque)
    load = base + steering_torque
    return omega_set - (load - engine.reference_torque(base)) / engine.governor_gain(omega_set, p)


@functools.lru_cache(maxsize=32)
def _engine(
    model: str,
    map_file: str | None,
    full_load_file: str | None,
    digests: tuple = (),
    governor: str = "prescribed",
    reference: str = "base_load",
) -> Engine:
    # ``digests``: the files' contents (sha256) are part of the cache key, as they are of the
    # architecture's (architectures/base.py): a file edited between two builds is read again
    m = load_bsfc_map(map_file) if (model == "bsfc_map" and map_file) else None
    fl = load_full_load_curve(full_load_file) if full_load_file else None
    return Engine(model, m, fl, governor, reference)


def engine_model(paramset: ParamSet) -> Engine:
    """The engine of a parameter set (cached; Willans line when ``engine.model`` is absent, the
    prescribed speed when ``engine.governor`` is)."""
    choices = getattr(paramset, "choices", {})
    files = getattr(paramset, "files", {})
    model = choices["engine.model"].value if "engine.model" in choices else "willans"
    governor = choices["engine.governor"].value if "engine.governor" in choices else "prescribed"
    reference = choices["engine.governor_reference"].value if "engine.governor_reference" in choices else "base_load"
    mfile = str(files["engine.bsfc_map"].file) if "engine.bsfc_map" in files else None
    ffile = str(files["engine.full_load"].file) if "engine.full_load" in files else None
    digests = tuple(file_digest(f) for f in (mfile, ffile) if f)
    return _engine(model, mfile, ffile, digests, governor, reference)


# ------------------------------------------------------------------------------ default data
# The synthetic default engine: a 3.33 L four-cylinder turbo-diesel of 55.4 kW at 2600 rpm.
# [src: domain notes, Kubota technical information] 55.4 kW at 2600 rpm, 265 N m at 1600 rpm,
# idle 800 rpm. Everything else is ASSUMPTION (engineering judgement, shaped like published
# maps of this class): the full-load torque between those points and the governor droop to a
# high idle of 2800 rpm, the friction and pumping mean effective pressure, the indicated
# efficiency, and the rich-combustion penalty near full load. Tuned so that the minimum BSFC is
# 223 g/kWh (domain notes: 210-230 g/kWh for this class) at 1400 rpm and 80 % load, 250 g/kWh
# at rated power, and the marginal BSFC below 60 % load is 184-206 g/kWh (domain notes:
# Willans eta_marg 0.40-0.45 gives 186-209 g/kWh).
DEFAULT_FULL_LOAD = (
    (800, 160.0),
    (1000, 200.0),
    (1200, 232.0),
    (1400, 255.0),
    (1600, 265.0),
    (1800, 263.0),
    (2000, 256.0),
    (2200, 244.0),
    (2400, 226.0),
    (2600, 203.5),
    (2700, 110.0),
    (2800, 0.0),
)
DISPLACEMENT = 3.331e-3  # [m^3] (the V3307's 3.3 L class; assumption, not in the domain notes)
LHV = 43.0e6  # [J/kg] domain notes (IPCC / DESNZ)
ETA_INDICATED = 0.455  # [-] peak, at 1500 rpm (assumption)
MAP_SPEEDS = tuple(range(800, 2801, 200))  # [rpm]
MAP_TORQUES = tuple(range(10, 281, 10))  # [N m]


def _friction_torque(n_rpm):
    """Friction + pumping torque [N m]: FMEP = 0.9 + 0.2 k + 0.05 k^2 bar, k = n / 1000 rpm (assumption)."""
    k = np.asarray(n_rpm) / 1000.0
    fmep = (0.9 + 0.2 * k + 0.05 * k * k) * 1e5
    return fmep * DISPLACEMENT / (4.0 * math.pi)


def synthetic_fuel_rate(n_rpm: npt.ArrayLike, torque: np.ndarray | float) -> np.ndarray:
    """Fuel rate [kg/s] of the synthetic default engine (the formula the default map samples).

    mdot * LHV = omega * (T + T_f(n)) * (1 + 0.08 x^3) / eta_i(n), x = T / T_fl(n) with the
    full-load torque up to rated speed (so the penalty does not blow up on the governor droop),
    eta_i(n) = 0.455 * (1 - 0.02 ((n - 1500 rpm) / 1000 rpm)^2).
    """
    n = np.asarray(n_rpm, dtype=float)
    omega = n * RPM
    fl = np.asarray(DEFAULT_FULL_LOAD[:10])
    x = np.asarray(torque, dtype=float) / np.interp(n, fl[:, 0], fl[:, 1])
    eta = ETA_INDICATED * (1.0 - 0.02 * ((n - 1500.0) / 1000.0) ** 2)
    return omega * (torque + _friction_torque(n)) * (1.0 + 0.08 * x**3) / (eta * LHV)


_MAP_HEADER = {
    "name": "synthetic BSFC map, 55.4 kW compact-loader diesel (Kubota V3307-DI-T class)",
    "source": (
        "SYNTHETIC, not measured: an ASSUMPTION shaped like published BSFC maps of 50-60 kW turbo-diesels, "
        "generated by effcompare/engine.py (python -m effcompare.engine, synthetic_fuel_rate) and anchored to the "
        "Kubota V3307-DI-T figures of the domain notes (55.4 kW at 2600 rpm, 265 N m at 1600 rpm, idle 800 rpm); "
        "replace with the engine maker's map"
    ),
    "formula": (
        "mdot*LHV = omega*(T + T_f(n))*(1 + 0.08*(T/T_fl(n))^3)/eta_i(n); T_f from FMEP = 0.9 + 0.2k + 0.05k^2 bar "
        "(k = n/1000 rpm) on 3.331 L; eta_i = 0.455*(1 - 0.02*((n - 1500)/1000)^2); LHV 43.0 MJ/kg; all assumption "
        "except the anchors above"
    ),
    "properties": (
        "min BSFC 223 g/kWh at 1400 rpm and 210 N m (domain notes: 210-230 g/kWh for this class), 250 g/kWh at "
        "rated power; marginal BSFC 184-206 g/kWh below 60 % load (domain notes: Willans 186-209); zero-torque fuel "
        "(extrapolated from the two lowest rows: friction and pumping) 0.54 L/h at 800 rpm, 2.9 L/h at 2600 rpm"
    ),
    "region": "points above the full-load curve (engine_full_load_55kw.csv) are the formula extrapolated: "
    "reached only in reported overload",
}

_FULL_LOAD_HEADER = {
    "name": "full-load torque curve, 55.4 kW compact-loader diesel (Kubota V3307-DI-T class)",
    "source": (
        "anchors from the domain notes (Kubota technical information): 55.4 kW at 2600 rpm (203.5 N m), 265 N m at "
        "1600 rpm, idle 800 rpm; the shape between them and the governor droop to 2800 rpm high idle are ASSUMPTION; "
        "written by effcompare/engine.py (python -m effcompare.engine)"
    ),
}


def write_default_engine_files(folder: str | Path) -> tuple[Path, Path]:
    """Write the synthetic default map and full-load curve (engine_*_55kw.csv) into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lines = [f"# {k}: {v}" for k, v in _MAP_HEADER.items()]
    lines.append("engine_speed_rpm,torque_Nm,bsfc_g_per_kWh")
    for n in MAP_SPEEDS:
        for t in MAP_TORQUES:
            bsfc = synthetic_fuel_rate(n, t) / (t * n * RPM) * 3.6e9
            lines.append(f"{n},{t},{bsfc:.3f}")
    map_path = folder / "engine_bsfc_map_55kw.csv"
    map_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    lines = [f"# {k}: {v}" for k, v in _FULL_LOAD_HEADER.items()]
    lines.append("engine_speed_rpm,full_load_torque_Nm")
    lines += [f"{n},{t:g}" for n, t in DEFAULT_FULL_LOAD]
    fl_path = folder / "engine_full_load_55kw.csv"
    fl_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return map_path, fl_path


if __name__ == "__main__":
    from .paths import ARCHITECTURE_DIR, SOURCE_ROOT

    if SOURCE_ROOT is None:
        raise SystemExit("run this from a source checkout: it rewrites the repository's architectures/data files")
    for p in write_default_engine_files(ARCHITECTURE_DIR / "data"):
        print(p)
