"""The one pure simulation: the model coupled to the cycle, and the adaptive Rosenbrock loop.

``simulate(arch, mechanics, options, n_out, per, params, cycle) -> dict of arrays`` is a pure
function of traced arrays: every numeric parameter is a leaf of ``params``, so ``jax.vmap`` runs a
batch of design variants through the same compiled code (``run(..., batched=True)``).

Integrator (docs/solver.md has the measurements behind each choice). The default is RODAS4 of
Hairer and Wanner (Solving ODEs II, 2nd ed. 1996, sec. IV.7; KPP's coefficients): six stages,
order 4, L-stable and stiffly accurate, its embedded third-order solution giving the error
estimate (``rodas4_step``). Per step: one exact Jacobian, one LU, six solves and five more
evaluations of f (in a ``lax.scan``, so that the program holds the model once). ``scheme="ros2"``
is the two-stage, second-order, L-stable Rosenbrock W-method of Verwer, Spee, Blom and
Hundsdorfer (SIAM J. Sci. Comput. 20, 1999), and always the fixed step (``method="fixed"``,
whose result is a smooth function of the parameters: ``size --refine`` differentiates it);
``scheme="rodas3"`` is the order-3 method of Sandu et al. (Atmos. Environ. 31, 1997), whose error
estimate lets small states (spool and swash near zero) through: not the default.

Why Rosenbrock methods: the hydraulic nodes are stiff (check valves open on a 0.1 bar laminar band
give eigenvalues near -1e5 1/s against a 5 Hz oil-column mode and an 80 Hz servovalve), so an
explicit method would need steps below 1e-5 s. These methods are L-stable and need no Newton
iteration: one LU of an n x n matrix per step and a fixed number of solves, a fixed cost that
vectorises under vmap with no per-variant branching. The Jacobian is exact (forward mode, one
tangent per colour of its structural pattern: ``effcompare/sparsity.py``); the states are scaled
to O(1) (``state_scale``) for the LU and the error norm.

The integrator's state is ``z = [x / scale, t, Q]``: the scaled model state, time (dt/dt = 1, so
the Jacobian holds df/dt and the non-autonomous problem keeps each method's order) and the
running integrals Q of every rate the model books (shaft and actuator power, each loss category,
the fuel rates, the squared tracking error). The integrals are quadrature states of the same ODE
(dQ/dt = rate(x, t), the rates' exact Jacobian in their rows, their columns zero), so the method
integrates them to its own order from its stages, and their embedded error estimate takes part in
the step's acceptance (``_energy_error``): each energy's error is held to ``rtol`` of the step's
energy throughput, so a steep event inside a step (a relief valve cracking, a check valve
snapping) sends the step back instead of being mis-integrated. Stored energy is a function of the
state and every architecture's instantaneous powers close exactly, so the balance residual
measures the integration error of the run alone.

Step size: a step is accepted when the RMS norm of the state error estimate, weighted by
atol + rtol |z| on the scaled state, and the energy norm are both at most 1 (rtol x the
architecture's ``tolerance_factor`` and ``rtol_factor``); an elementary controller picks the next
step. Steps are at most ``max_step`` (50 ms) long. With time series they land on every output
sample (the series are the states at the samples); a sweep (no time series) lands on none, so a
sweep's row and the recorded run of the same design take different steps and agree at the error
control's level (tests/integration/test_batch_equals_single.py: every energy category within
0.2 % of the shaft energy on generated cycles and designs). The cycle rows: where the
architecture's command rate is continuous (``command_rate`` over ``control.rate_window``:
dc_pump, electric) steps cross them under error control; where it is the table's staircase slope
(valve_hydrostatic's operator, or a window of 0) they land on every row.

A design near a branch point of the equations (dc_pump short_loading near 8.03 s, where the
pilot-operated check valve A nearly closes) can take either branch at an error of the
tolerance's order: a step of that size in a sweep's energy curve is a sign of it.

Under vmap each variant keeps its own step in a while loop per output interval (with time series)
or in one while loop over the whole cycle (without: a sweep's variants need not wait for each
other at every sample); a variant whose state becomes non-finite, or that needs more than
``max_steps_per_sample`` attempts in one interval, stops and is marked (``finite`` false, and
``solver.stalled``), and the others go on. Memory: the loop carries only the state and the running
extrema; time series are decimated to ``output_interval`` (or not recorded at all for sweeps), so
a batch's memory grows with the variant count, not variants x steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from . import linalg, sparsity
from .engine import engine_model
from .lookup import CycleArrays, inputs_at, row_index, table_rate
from .mechanics import Inputs, Mechanics
from .options import TRACED, SolverOptions
from .rosenbrock import GAMMA, rodas3_step, rodas4_step

if TYPE_CHECKING:
    from .architectures import Architecture
    from .paramtree import ParamTree

_T_EPS = 1e-9  # [s] adaptive: a cycle row or sample this close ahead counts as reached


ENGINE_STATE_SCALE = 100.0  # [rad/s] scale of the governed engine's speed state (~1000 rpm)


def model_initial_state(arch: Architecture, mech: Mechanics, p: ParamTree, inp0: Inputs) -> jax.Array:
    """The model state at the cycle's start, ``[architecture, mechanics, (engine speed)]`` (SI).

    With the governed engine (``engine.governor``, effcompare/engine.py) its speed is the last
    state, starting at the steady speed under the first row's base load; the architecture and
    mechanics start from the inputs at that speed."""
    engine = engine_model(arch.paramset)
    if engine.governed:
        omega0 = engine.initial_speed(inp0.engine_speed, inp0.base_torque, p)
        inp0 = inp0._replace(engine_speed=omega0)
    xm0 = mech.initial(p, inp0)
    xa0 = arch.initial_state(p, inp0, inp0.articulation_cmd)
    parts = [xa0, xm0] + ([jnp.reshape(omega0, (1,))] if engine.governed else [])
    return jnp.concatenate(parts)


def model_state_scale(arch: Architecture, mech: Mechanics) -> tuple[float, ...]:
    """The scale of each model state (``model_initial_state``'s layout)."""
    extra = (ENGINE_STATE_SCALE,) if engine_model(arch.paramset).governed else ()
    return tuple(arch.state_scale) + tuple(mech.state_scale) + extra


def _system(arch, mech: Mechanics, p, cyc: CycleArrays):
    """f(y, t) -> (dy/dt, aux) for the coupled architecture + mechanics (+ governed engine) (SI
    state, ``model_initial_state``'s layout).

    Governed engine: the cycle's speed is the governor's set point and the architecture sees the
    engine's actual speed (``Inputs.engine_speed``); the rates gain the engine's brake power and
    the base load's power (``engine_brake``, ``engine_base``: the engine balance)."""
    na = len(arch.state_names)
    engine = engine_model(arch.paramset)  # static: map and full-load curve are constants
    governed = engine.governed

    def f(y, t):
        inp = inputs_at(cyc, t, p, mech)
        omega_set = inp.engine_speed
        xa = y[:na]
        if governed:
            omega = y[-1]
            xm = y[na:-1]
            inp = inp._replace(engine_speed=omega)
        else:
            xm = y[na:]
        phi, phid = mech.articulation(xm)
        ev = arch.evaluate(xa, phi, phid, inp, p)
        dxm, msig = mech.derivatives(xm, ev.joint_torque, inp, p)
        engine_rates: dict = {}
        engine_signals: dict = {}
        if governed:
            domega, brake, steer = engine.speed_derivative(omega, omega_set, inp.base_torque, ev.shaft_power, p)
            set_rate = table_rate(cyc, cyc.engine_speed, t)  # d(omega_s)/dt
            omega_free, torque_free = engine.free_operating_point(omega_set, set_rate, inp.base_torque, p)
            fuel_steer, fuel_machine = engine.governed_fuel_rates(omega, brake, omega_free, torque_free, p)
            droop = (omega_set - omega) / omega_set
            engine_rates = {
                "engine_brake": brake * omega,
                "engine_base": inp.base_torque * omega,
                # the work a stalled engine's faded deceleration holds back (0 above the stall speed)
                "engine_stall": (brake - inp.base_torque - steer) * omega - p.engine.inertia * omega * domega,
            }
            engine_signals = {
                "engine_speed_set_rpm": omega_set * 30.0 / math.pi,
                "engine_torque_Nm": brake,
                "engine_droop_pct": droop * 100.0,
                "engine_droop_excess": droop - p.engine.droop_max,
                "engine_kinetic_energy_J": 0.5 * p.engine.inertia * omega * omega,
            }
            dy = jnp.concatenate([ev.dx, dxm, jnp.reshape(domega, (1,))])
        else:
            fuel_steer, fuel_machine = engine.steering_fuel_rates(inp.engine_speed, inp.base_torque, ev.shaft_power, p)
            dy = jnp.concatenate([ev.dx, dxm])
        # governed: the load's torque above the full-load curve at the actual speed (reported; the
        # engine's inertia carries it while the speed falls); prescribed: the feasibility limit
        overload = engine.overload(inp.engine_speed, inp.base_torque, ev.shaft_power)
        err = inp.articulation_cmd - phi
        rates = {
            "shaft": ev.shaft_power,
            "actuator": ev.actuator_power,
            **{f"loss_{k}": v for k, v in ev.losses.items()},
            "fuel_steering": fuel_steer,
            "fuel_machine": fuel_machine,
            "tracking_sq": err * err,
            **engine_rates,
        }
        signals = {
            **ev.signals,
            **msig,
            "time_s": t,
            "articulation_cmd_deg": jnp.degrees(inp.articulation_cmd),
            "articulation_deg": jnp.degrees(phi),
            "articulation_rate_deg_s": jnp.degrees(phid),
            "speed_kmh": inp.speed * 3.6,
            "engine_speed_rpm": inp.engine_speed * 30.0 / math.pi,
            "shaft_power_W": ev.shaft_power,
            "fuel_rate_g_s": fuel_steer * 1e3,
            "machine_fuel_rate_g_s": fuel_machine * 1e3,
            "engine_overload_Nm": overload,
            "stored_energy_J": ev.stored_energy,
            "tracking_error_deg": jnp.degrees(err),
            **{f"loss_{k}_W": v for k, v in ev.losses.items()},
            **engine_signals,
        }
        return dy, {"rates": rates, "signals": signals}

    return f

def _extrema(sig):
    """Running extrema tracked over every step: name -> (signal key, 'max'|'min', transform)."""
    return {
        "tracking_max": jnp.abs(sig["tracking_error_deg"]),
        "peak_pressure": sig.get("peak_pressure_Pa", jnp.nan),
        "peak_shaft_power": sig["shaft_power_W"],
        "min_low_pressure": -sig.get("low_pressure_Pa", jnp.nan),
        "peak_motor_current": jnp.abs(sig.get("motor_current_A", jnp.nan)),
        "peak_bus_power": sig.get("bus_power_W", jnp.nan),
        "peak_motor_voltage": jnp.abs(sig.get("motor_voltage_V", jnp.nan)),
        # base + steering torque above the engine's full-load torque: largest excess, and the
        # first time it is positive (as -t, so that the running max keeps the earliest)
        "engine_overload": sig["engine_overload_Nm"],
        "engine_overload_first": jnp.where(sig["engine_overload_Nm"] > 0.0, -sig["time_s"], -jnp.inf),
        # the engine's lowest speed (as -rpm); governed: its largest droop below the set point [%]
        # and the first time the droop passes engine.droop_max (as -t)
        "engine_speed_min": -sig["engine_speed_rpm"],
        **(
            {
                "engine_droop": sig["engine_droop_pct"],
                "engine_droop_first": jnp.where(sig["engine_droop_excess"] > 0.0, -sig["time_s"], -jnp.inf),
            }
            if "engine_droop_pct" in sig
            else {}
        ),
    }


# [J/s] power scale of the energy integrals' absolute tolerance: a step's energy error may be
# ``atol`` x this x the step length even where almost no power flows (a steering system at rest)
ENERGY_RATE_SCALE = 1e3
# [kg/s] the same for the fuel integrals: 1 kW at a diesel's typical 250 g/kWh
FUEL_RATE_SCALE = 1e3 * 0.25 / 3.6e6
# the running integrals that are not under error control (a metric's integrand, not an energy)
_UNCONTROLLED = ("tracking_sq",)


def simulate(
    arch: Architecture,
    mech: Mechanics,
    options: SolverOptions,
    n_out: int,
    per: int,
    p: ParamTree,
    cyc: CycleArrays,
    tol: jax.Array | None = None,
    *,
    step_record: int = 0,
    replay: Callable[..., jax.Array] | None = None,
) -> dict[str, Any]:
    """Simulate one variant (pure; jit with arch, mech, options, n_out, per, step_record and
    replay static).

    ``step_record`` (adaptive only; 0: off, the programs of every other run): the capacity of a
    record of the accepted steps, ``out["step_record"]`` = {"h": each accepted step's length,
    "t": the time it ends at}, zero past the run's ``solver.steps`` (a run with more steps than
    the capacity writes only the first ones: the caller compares ``solver.steps`` with it).
    ``replay``: ``replay(step, z0, m) -> z_end`` in place of the adaptive loop, ``step(z, h)``
    the scheme's step (new state, error estimate, aux, solves passed), ``z0`` the integrator's
    initial state, ``m`` the index of time in it; the result is then only {"integrals": ...}
    (effcompare/adjoint.py: the recorded steps again, differentiated in reverse mode).

    ``tol``: the adaptive run's tolerances, step limits and row and sample landings as a traced
    array, in the order of ``options.TRACED`` (``SolverOptions.traced_values``), in place of
    ``options``' own: compiled programs take them so (``solver._compiled``), and runs that differ
    only in them share one.

    The integrator's state is ``z = [x / scale, t, Q]``: the scaled model state (architecture,
    mechanics and, with the governed engine, the engine's speed: ``model_initial_state``), time
    (dt/dt = 1) and the running integrals Q of every rate the model books (shaft and actuator
    power, each loss, the fuel rates, the squared tracking error, the governed engine's brake and
    base-load power; dQ/dt = rate(x, t)). The quadratures are part of
    the ODE the Rosenbrock method solves, with the exact Jacobian of the rates in its rows (their
    columns are zero: nothing depends on Q), so an integral is computed to the method's order from
    its stages and carries the embedded error estimate like any state. The step is accepted only
    when the energies' errors are within tolerance too (``_energy_error``): a steep event (a relief
    valve cracking, a check valve snapping) inside a long step sends the step back instead of being
    mis-integrated, and the balance residual is held at the error control's level whatever the
    valve laws' steepness.
    """
    f = _system(arch, mech, p, cyc)
    inp0 = inputs_at(cyc, jnp.asarray(0.0), p, mech)
    y0 = model_initial_state(arch, mech, p, inp0)
    scale = jnp.asarray(model_state_scale(arch, mech))
    m = y0.shape[0]  # model states; z[m] is time, z[m + 1:] the integrals
    ne = 1 if engine_model(arch.paramset).governed else 0  # the governed engine's speed: the last model state
    na, nm = len(arch.state_names), m - len(arch.state_names) - ne
    duration = cyc.duration
    # the rates' names, in the order of the integrals in z (read off a trace: nothing is computed)
    rate_shapes = jax.eval_shape(lambda: f(y0, jnp.asarray(0.0))[1]["rates"])
    rkeys = list(rate_shapes)
    nq = len(rkeys)
    # the states the error norm counts (a Union's selected model; all states otherwise), time excluded
    mw = mech.error_weights(inp0)
    weights = jnp.concatenate([jnp.ones(na), jnp.ones(nm) if mw is None else mw, jnp.ones(ne)])
    eye = jnp.eye(m)

    def rvec(rates):
        return jnp.stack([rates[k] for k in rkeys])

    def evec(signals):
        e = _extrema(signals)
        return jnp.stack([e[k] for k in ekeys])

    def augmented(sys_f):
        def rhs(z):
            dy, aux = sys_f(z[:m] * scale, z[m])
            return jnp.concatenate([dy / scale, jnp.ones(1), rvec(aux["rates"])]), aux

        return rhs

    rhs_aug = augmented(f)

    def g(z):
        out, aux = rhs_aug(z)
        return out, (out, aux)

    # traced once and reused as a jaxpr: the step calls g (and its Jacobian) in several places, and
    # each call would re-run the model's Python (tracing time). XLA inlines the call: the same
    # program, bitwise the same results
    g = jax.jit(g)
    z0 = jnp.concatenate([y0 / scale, jnp.zeros(1 + nq)])
    if options.sparse_jacobian:  # one tangent per colour of the structural pattern (sparsity.py)

        def rhs(z, p, cyc):
            return augmented(_system(arch, mech, p, cyc))(z)[0]

        jacobian = sparsity.jacfwd(g, sparsity.jacobian_pattern(rhs, z0, p, cyc))
    else:
        jacobian = jax.jacfwd(g, has_aux=True)

    def factorize(jac, gh):
        """solve(r) -> (u, ok) with (I - gh J) u = r for z = [x, t, Q]. Time and the integrals
        feed nothing (their columns of J are zero) and dt/dt = 1 (the time row is zero), so only
        the state rows are factored:

            u_t = r_t,   (I - gh J_xx) u_x = r_x + gh J_xt u_t,   u_Q = r_Q + gh (J_Qx u_x + J_Qt u_t)."""
        w = eye - gh * jac[:m, :m]
        jt = gh * jac[:m, m]
        jq = gh * jac[m + 1 :, : m + 1]
        if options.method == "fixed" or options.linear_solver != "lanes":  # LAPACK's pivoted LU
            # (the fixed step is differentiated by size --refine: custom_vmap has no reverse mode)
            lu_pivoted = jsl.lu_factor(w)

            def solve_x(r):
                return jsl.lu_solve(lu_pivoted, r), jnp.asarray(True)
        else:
            lu_lanes = linalg.factor(w)  # batch-vectorised elimination, backward-error-checked (effcompare/linalg.py)

            def solve_x(r):
                return linalg.solve(lu_lanes, r)

        def solve(r):
            ux, ok = solve_x(r[:m] + jt * r[m])
            uxt = jnp.concatenate([ux, r[m : m + 1]])
            uq = r[m + 1 :] + jnp.dot(jq, uxt, precision=jax.lax.Precision.HIGHEST)
            return jnp.concatenate([uxt, uq]), ok

        return solve

    def ros2(z, h):
        """One ROS2 step from z: (z_new, error estimate, aux at z, linear solves passed their check)."""
        jac, (f0, aux0) = jacobian(z)
        solve = factorize(jac, GAMMA * h)
        k1, ok1 = solve(f0)
        f1, _ = g(z + h * k1)
        k2, ok2 = solve(f1 - 2.0 * k1)
        return z + (1.5 * h) * k1 + (0.5 * h) * k2, (0.5 * h) * (k1 + k2), aux0, ok1 & ok2

    def stiffly_accurate(step):
        def one(z, h):
            z_new, err, aux0, ok, _, _ = step(g, factorize, z, h, jacobian)
            return z_new, err, aux0, ok

        return one

    adaptive_steps = {"rodas3": stiffly_accurate(rodas3_step), "rodas4": stiffly_accurate(rodas4_step), "ros2": ros2}
    rstep = adaptive_steps[options.scheme] if options.method == "adaptive" else ros2

    if replay is not None:
        z_end = replay(rstep, z0, m)
        return {"integrals": {k: z_end[m + 1 + i] for i, k in enumerate(rkeys)}}

    _, (_, aux_start) = g(z0)
    ext0 = {k: jnp.full_like(v, -jnp.inf) for k, v in _extrema(aux_start["signals"]).items()}
    ekeys = list(ext0)

    if options.method == "fixed":
        h = duration / (n_out * per)

        def step(carry, _):
            z, ext = carry
            z_new, _, aux0, _ = rstep(z, h)
            return (z_new, jnp.fmax(ext, evec(aux0["signals"]))), None

        def sample(carry, _):
            _, (_, aux) = g(carry[0])
            carry, _ = jax.lax.scan(step, carry, None, length=per)
            return carry, (aux["signals"] if options.record else None)

        (z_end, ext), series = jax.lax.scan(sample, (z0, jnp.stack([ext0[k] for k in ekeys])), None, length=n_out)
        stats = {
            "steps": jnp.asarray(n_out * per),
            "rejected": jnp.asarray(0),
            "min_step": h,
            "max_step": h,
            "stalled_at": jnp.asarray(jnp.nan),
            "stalled": jnp.asarray(False),
            "lu_rejections": jnp.asarray(0),
        }
        alive = jnp.asarray(True)
    else:
        factor = float(arch.tolerance_factor)  # declared by the contract (architectures/base.py)
        if tol is None:
            rtol0, atol0, dt0, dt_min, max_step, max_iters, _, _ = (getattr(options, k) for k in TRACED)
            land_rows = options.lands_on_rows(p)
            # time series: steps land on every sample
            land: bool | jax.Array = options.record or options.land_on_samples
        else:
            rtol0, atol0, dt0, dt_min, max_step, max_iters, land_mode, land_samples = (
                tol[i] for i in range(len(TRACED)))
            land_rows = options.lands_on_rows(p, land_mode)
            # time series: steps land on every sample; without, where the traced setting says so
            land = True if options.record else land_samples > 0.5
        rtol, atol = rtol0 * factor * float(arch.rtol_factor), atol0 * factor
        # this cycle's own samples (a batch of cycles shares the longest one's count n_out; a
        # shorter cycle keeps its own output_interval and holds its end state for the rest)
        n_own = jnp.maximum(1, jnp.ceil(duration / options.output_interval - 1e-9)).astype(jnp.int32)
        interval = duration / n_own
        tgrid = cyc.time
        energy_error = _energy_error(rkeys, rtol, atol)

        def attempt(c, t_target):
            z, ext, h, alive, st, iters = c
            t = z[m]
            t_stop = jnp.where(land, t_target, duration)
            if land_rows is not False:  # the next cycle row after t: the inputs' slopes jump there
                row = jnp.clip(row_index(cyc, t + _T_EPS), 0, tgrid.shape[0] - 1)
                t_row = jnp.minimum(t_stop, jnp.where(tgrid[row] > t, tgrid[row], t_stop))
                t_stop = t_row if land_rows is True else jnp.where(land_rows, t_row, t_stop)
            hh = jnp.minimum(jnp.minimum(h, t_stop - t), max_step)
            clipped = hh < h
            z_new, err, aux0, solved = rstep(z, hh)
            ext = jnp.fmax(ext, evec(aux0["signals"]))  # at z: an accepted point
            sc = atol + rtol * jnp.maximum(jnp.abs(z[:m]), jnp.abs(z_new[:m]))
            en_x = jnp.sqrt(jnp.sum(weights * jnp.square(err[:m] / sc)) / jnp.sum(weights))
            en = jnp.maximum(en_x, energy_error(err[m + 1 :], z_new[m + 1 :] - z[m + 1 :], hh))
            finite = jnp.all(jnp.isfinite(z_new)) & jnp.isfinite(en)
            en = jnp.where(finite, en, jnp.inf)
            # a factorisation that failed its backward-error check rejects the step (quartered below:
            # W -> I as h -> 0, where the elimination without row exchanges is stable)
            lu_reject = finite & ~solved & (hh > dt_min)
            accept = ((en <= 1.0) | ((hh <= dt_min) & finite)) & ~lu_reject
            # elementary controller, at most 2x up: exponent 1/(q+1) for the embedded order q (RODAS4
            # 1/4, RODAS3 1/3, ROS2 1/2). After a rejection the step shrinks faster (one order lower:
            # RODAS4 err^-1/3, RODAS3 err^-1/2, ROS2 1/err):
            # at a slope jump (valve switching, servo input step) the error falls one order slower
            # than in smooth flow, and the smooth-flow cut would be rejected again
            en_ = jnp.where(en > 0, en, 1e-10)
            grow, cut = {"rodas4": (0.25, 1.0 / 3.0), "rodas3": (1.0 / 3.0, 0.5)}.get(options.scheme, (0.5, 1.0))
            fac = jnp.where(en_ <= 1.0, jnp.clip(0.9 * en_**-grow, 0.2, 2.0), jnp.clip(0.9 * en_**-cut, 0.1, 0.9))
            h_next = hh * jnp.where(lu_reject, 0.25, fac)
            h_next = jnp.where(accept & clipped, jnp.maximum(h_next, h), h_next)
            # the step sequence is held fixed under differentiation (forward-mode derivatives of a
            # run are those of the same steps at the perturbed parameters, as a fixed step's are):
            # through the controller's err^-1/4 the tangent of a near-zero error estimate is unbounded
            h_next = jax.lax.stop_gradient(jnp.maximum(h_next, dt_min))
            t_new = jnp.where(hh >= t_stop - t, t_stop, t + hh)
            z = jnp.where(accept, z_new.at[m].set(t_new), z)
            if step_record:  # the accepted step at its index; a rejected one's index is out of range: no write
                at = jnp.where(accept, st["steps"], step_record)
                recorded = {k: st[k].at[at].set(v, mode="drop") for k, v in (("record_h", hh), ("record_t", t_new))}
            st = {
                "steps": st["steps"] + accept.astype(st["steps"].dtype),
                "rejected": st["rejected"] + (~accept).astype(st["rejected"].dtype),
                "min_step": jnp.where(accept, jnp.minimum(st["min_step"], hh), st["min_step"]),
                "max_step": jnp.where(accept, jnp.maximum(st["max_step"], hh), st["max_step"]),
                "stalled_at": st["stalled_at"],
                "lu_rejections": st["lu_rejections"] + lu_reject.astype(st["steps"].dtype),
                **(recorded if step_record else {}),
            }
            iters = iters + 1
            within = iters < max_iters
            st["stalled_at"] = jnp.where(alive & ~within & jnp.all(jnp.isfinite(z)), z[m], st["stalled_at"])
            alive = alive & jnp.all(jnp.isfinite(z)) & within
            return (z, ext, h_next, alive, st, iters)

        def sample(carry, k):
            _, (_, aux) = g(carry[0])
            t_target = jnp.where(k >= n_own - 1, duration, (k + 1) * interval)
            c = carry + (jnp.asarray(0),)
            c = jax.lax.while_loop(lambda c: c[3] & (c[0][m] < t_target - _T_EPS), lambda c: attempt(c, t_target), c)
            return c[:-1], (aux["signals"] if options.record else None)

        def whole(c):
            """No time series: one while loop over the whole cycle, the same attempts as ``sample``'s.

            Each variant keeps its own sample index k (and, with ``land_on_samples``, lands on the
            same samples, so that a sweep takes exactly the steps of a recorded run), but the
            variants of a batch do not wait for each other at every sample: the loop runs as many
            attempts as the busiest variant needs over the cycle, not the sum over the samples of
            the busiest in each."""

            def body(c):
                k = c[-1]
                t_target = jnp.where(k >= n_own - 1, duration, (k + 1) * interval)
                c = attempt(c[:-1], t_target)
                t = c[0][m]
                reached = t >= t_target - _T_EPS
                # without landing a step may pass several samples: k follows the time
                k_new = jnp.where(land, k + 1,
                                  jnp.minimum(jnp.floor((t + _T_EPS) / interval).astype(k.dtype), n_own - 1))
                return c[:-1] + (jnp.where(reached, 0, c[-1]), jnp.where(reached, k_new, k))

            c = jax.lax.while_loop(
                lambda c: c[3] & (c[0][m] < duration - _T_EPS), body, c + (jnp.asarray(0), jnp.asarray(0))
            )
            return c[:-2]

        st0 = {
            "steps": jnp.asarray(0),
            "rejected": jnp.asarray(0),
            "min_step": jnp.asarray(jnp.inf),
            "max_step": jnp.asarray(0.0),
            "stalled_at": jnp.asarray(jnp.nan),
            "lu_rejections": jnp.asarray(0),
            **({"record_h": jnp.zeros(step_record), "record_t": jnp.zeros(step_record)} if step_record else {}),
        }
        h0 = jnp.asarray(dt0, dtype=z0.dtype)
        carry0 = (z0, jnp.stack([ext0[k] for k in ekeys]), h0, jnp.asarray(True), st0)
        if options.record:
            (z_end, ext, _, alive, stats), series = jax.lax.scan(sample, carry0, jnp.arange(n_out))
        else:
            z_end, ext, _, alive, stats = whole(carry0)
        h = duration / jnp.maximum(stats["steps"], 1)
        stats["stalled"] = jnp.isfinite(stats["stalled_at"])
        record = {"h": stats.pop("record_h"), "t": stats.pop("record_t")} if step_record else None

    integrals = {k: z_end[m + 1 + i] for i, k in enumerate(rkeys)}
    _, (_, aux_end) = g(z_end)
    e_end = evec(aux_end["signals"])
    extrema = {k: jnp.fmax(ext[i], e_end[i]) for i, k in enumerate(ekeys)}
    out = {
        "integrals": integrals,
        "extrema": extrema,
        "stored_start": aux_start["signals"]["stored_energy_J"],
        "stored_end": aux_end["signals"]["stored_energy_J"],
        "final_state": z_end[: m - ne] * scale[: m - ne],  # architecture and mechanics
        "finite": alive & jnp.all(jnp.isfinite(z_end)),
        "duration": duration,
        "step": h,  # fixed: the step; adaptive: the mean accepted step
        "solver": stats,
    }
    if ne:
        out["engine_kinetic_start"] = aux_start["signals"]["engine_kinetic_energy_J"]
        out["engine_kinetic_end"] = aux_end["signals"]["engine_kinetic_energy_J"]
        out["engine_speed_end"] = z_end[m - 1] * scale[m - 1]
    if step_record and options.method != "fixed":
        out["step_record"] = record
    if options.record:
        last = jax.tree_util.tree_map(lambda a: a[None], aux_end["signals"])
        out["series"] = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), series, last)
    return out


def _energy_error(rkeys, rtol, atol):
    """``norm(err, delta, h)``: the error of a step's integrals against their tolerance (<= 1 passes).

    ``err``: the embedded error estimate of each integral, ``delta``: its increment over the step,
    ``h``: the step. The energies (shaft, actuator and every loss) share one scale, the step's
    energy throughput: ``rtol`` x the sum of their |increments| + ``atol`` x ``ENERGY_RATE_SCALE`` x h,
    so that the errors of the steps add up to at most about ``rtol`` of the energy that flows over
    the cycle, whichever category a steep event falls in. Each fuel integral is held to ``rtol`` of
    its own increment (+ ``atol`` x ``FUEL_RATE_SCALE`` x h). The governed engine's brake and
    base-load energies (``engine_*``) share a scale of their own, their throughput over the step
    (tens of kW: in the steering's scale they would loosen its control). The largest ratio counts."""
    energy = np.array([k in ("shaft", "actuator") or k.startswith("loss_") for k in rkeys])
    fuel = np.array([k.startswith("fuel_") for k in rkeys])
    engine = np.array([k.startswith("engine_") for k in rkeys])
    unknown = [
        k
        for k in rkeys
        if not (
            k in ("shaft", "actuator")
            or k.startswith(("loss_", "fuel_", "engine_"))
            or k in _UNCONTROLLED
        )
    ]
    if unknown:
        raise ValueError(f"integrals with no error scale: {unknown}")

    def norm(err, delta, h):
        throughput = jnp.sum(jnp.where(energy, jnp.abs(delta), 0.0))
        sc = jnp.where(
            energy, rtol * throughput + atol * ENERGY_RATE_SCALE * h, rtol * jnp.abs(delta) + atol * FUEL_RATE_SCALE * h
        )
        ratio = jnp.where(energy | fuel, jnp.abs(err) / sc, 0.0)
        if engine.any():  # the governed engine's brake and base-load energies: their own throughput
            engine_sc = rtol * jnp.sum(jnp.where(engine, jnp.abs(delta), 0.0)) + atol * ENERGY_RATE_SCALE * h
            ratio = jnp.where(engine, jnp.abs(err) / engine_sc, ratio)
        return jnp.max(ratio)

    return norm
