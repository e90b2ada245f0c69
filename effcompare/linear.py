"""Linear models of the coupled architecture + mechanics at an operating point.

The model is the simulation's own right-hand side (``solver._system``'s coupling of
``Architecture.evaluate`` and ``Mechanics.derivatives``), written as ``f(x, u) -> (dx/dt, y)``
with the inputs ``u`` as arguments instead of a cycle table, and differentiated by forward mode
(``jax.jacfwd``, float64):

    dx/dt = A (x - x0) + B (u - u0),     y = y0 + C (x - x0) + D (u - u0)

``A`` is the closed-loop linearisation: the architecture's controller (the articulation
feedback, the command-rate feedforward, the swash or valve servo) is part of the model, as it
is in the simulation, so the articulation command enters through ``B`` and the eigenvalues are
those of the controlled machine.

States: the architecture's states then the mechanics' (SI, names as ``state_names``). The energy
integrals the solver books (shaft, actuator, losses, fuel) are quadratures outside the model
state; a state whose column of ``A`` and ``C`` is zero (nothing depends on it: a pure
integrator) is left out as well (``quadratures``; none of the built-in architectures has one).

Inputs (display units, as the time-series columns): ``articulation_cmd_deg``,
``articulation_cmd_rate_deg_s`` (the controller's differentiated set-point, a separate input
because the controller reads it; at a hold both are held, the rate at 0), ``speed_kmh`` and
``engine_speed_rpm`` (the engine's actual speed: the governed engine's own speed state and
governor, ``engine.governor``, are not part of the linear model; the pumps see the speed as an
input). Outputs: time-series signals (``articulation_deg``, ``actuator_force_N``,
the pressures ``p_*_bar`` of hydraulic architectures, the travelling mechanics' yaw rate and
lateral velocity), whichever of them the architecture and mechanics give.

Operating points: ``equilibrium`` solves dx/dt = 0 at held inputs on the scaled states by damped
Newton (minimum-norm steps, which leave alone the directions in which the equilibrium is not
unique: the standstill tire wind-up, whose anchor is wherever the frame came to rest) and, where
that stalls, pseudo-transient continuation, refusing one that does not converge (``RunError``
with the residual); or the state of a cycle's run at a time (``api.linearize(cycle=...,
at=...)``), where dx/dt need not be 0.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from .errors import RunError
from .mechanics import Inputs, Mechanics

if TYPE_CHECKING:
    import pandas as pd
    from scipy.signal import StateSpace

    from .architectures import Architecture
    from .paramtree import ParamTree

INPUT_NAMES = ("articulation_cmd_deg", "articulation_cmd_rate_deg_s", "speed_kmh", "engine_speed_rpm")
# the time-series signals offered as outputs, in this order, where the model gives them
OUTPUT_CANDIDATES = ("articulation_deg", "articulation_rate_deg_s", "actuator_force_N", "p_A_bar", "p_B_bar",
                     "p_LP_bar", "yaw_rate_deg_s", "lateral_velocity_m_s")
DEG = math.pi / 180.0
RPM = math.pi / 30.0

NEWTON_TOL = 1e-9  # [1/s] RMS of dx/dt / state_scale at an accepted equilibrium
NEWTON_MAX_ITER = 200  # pseudo-transient steps


def inputs_from_u(u: jax.Array, base: Inputs) -> Inputs:
    """The mechanics' ``Inputs`` with the linear model's inputs ``u`` (INPUT_NAMES, display
    units) put in: the other fields (time, acceleration, base torque, tire friction, the
    mechanics selector) are those of ``base``."""
    return base._replace(
        articulation_cmd=u[0] * DEG,
        articulation_cmd_rate=u[1] * DEG,
        speed=u[2] / 3.6,
        engine_speed=u[3] * RPM,
    )


def model(arch: Architecture, mech: Mechanics, outputs: Sequence[str]) -> Callable:
    """``f(x, u, p, base) -> (dx/dt, y)``: the coupled right-hand side of ``solver._system`` with
    the inputs as an argument, and the named output signals ``y``."""
    na = len(arch.state_names)

    def f(x, u, p, base):
        inp = inputs_from_u(u, base)
        xa, xm = x[:na], x[na:]
        phi, phid = mech.articulation(xm)
        ev = arch.evaluate(xa, phi, phid, inp, p)
        dxm, msig = mech.derivatives(xm, ev.joint_torque, inp, p)
        sig = {**ev.signals, **msig, "articulation_deg": jnp.degrees(phi), "articulation_rate_deg_s": jnp.degrees(phid)}
        y = jnp.stack([jnp.asarray(sig[k], dtype=x.dtype) for k in outputs]) if outputs else jnp.zeros(0)
        return jnp.concatenate([ev.dx, dxm]), y

    return f


def available_outputs(
    arch: Architecture, mech: Mechanics, x: jax.Array, u: jax.Array, p: ParamTree, base: Inputs
) -> tuple[str, ...]:
    """The OUTPUT_CANDIDATES this architecture and mechanics give (read off a trace)."""
    na = len(arch.state_names)

    def signals(x):
        inp = inputs_from_u(u, base)
        phi, phid = mech.articulation(x[na:])
        ev = arch.evaluate(x[:na], phi, phid, inp, p)
        _, msig = mech.derivatives(x[na:], ev.joint_torque, inp, p)
        return {**ev.signals, **msig}

    have = set(jax.eval_shape(signals, x)) | {"articulation_deg", "articulation_rate_deg_s"}
    if "yaw_rate" not in mech.state_names:  # the standstill model reports them as zeros
        have -= {"yaw_rate_deg_s", "lateral_velocity_m_s"}
    return tuple(k for k in OUTPUT_CANDIDATES if k in have)


@functools.lru_cache(maxsize=8)
def jacobians(arch: Architecture, mech: Mechanics, outputs: tuple[str, ...]) -> jax.stages.Wrapped:
    """Jitted ``(x, u, p, base) -> (dx/dt, y, A, B, C, D)`` (one compile per architecture,
    mechanics and output set)."""
    f = model(arch, mech, outputs)

    def all_of(x, u, p, base):
        dx, y = f(x, u, p, base)
        a, c = jax.jacfwd(f, argnums=0)(x, u, p, base)
        b, d = jax.jacfwd(f, argnums=1)(x, u, p, base)
        return dx, y, a, b, c, d

    return jax.jit(all_of)


@dataclasses.dataclass(frozen=True)
class OperatingPoint:
    x: np.ndarray
    residual: float  # RMS of dx/dt / state_scale [1/s]
    iterations: int


def _rms(dx, scale) -> tuple[np.ndarray, float]:
    r = np.asarray(dx) / scale
    return r, float(np.sqrt(np.mean(r * r)))


def _newton(jac, x, u, p, base, scale, tol, max_iter):
    """Damped Newton: minimum-norm least-squares steps (singular values below 1e-12 of the largest
    dropped: the directions in which the equilibrium is not unique stay where they are), halved
    until the residual falls (Armijo). Returns (x, residual, steps, converged)."""
    dx, _, a, *_ = jac(x, u, p, base)
    r, res = _rms(dx, scale)
    for it in range(max_iter):
        if res <= tol:
            return x, res, it, True
        jz = np.asarray(a) * scale[None, :] / scale[:, None]
        dz = -np.linalg.lstsq(jz, r, rcond=1e-12)[0]
        lam = 1.0
        for _ in range(30):
            xn = x + lam * dz * scale
            dxn, _, an, *_ = jac(xn, u, p, base)
            rn, resn = _rms(dxn, scale)
            if math.isfinite(resn) and resn <= (1.0 - 1e-4 * lam) * res:
                break
            lam *= 0.5
        else:
            return x, res, it, False
        x, a, r, res = xn, an, rn, resn
    return x, res, max_iter, res <= tol


def equilibrium(jac: Callable[..., Any], x_guess: np.ndarray, u: np.ndarray, p: ParamTree, base: Inputs,
                scale: np.ndarray, *, tol: float = NEWTON_TOL, max_iter: int = NEWTON_MAX_ITER) -> OperatingPoint:
    """dx/dt = 0 at held inputs ``u``, on the scaled states z = x / scale.

    Damped Newton from ``x_guess`` (``_newton``); where it stalls (a far guess: the 3-DOF
    travelling model at 20 km/h), pseudo-transient continuation: implicit Euler steps of the
    model, (I / h - J) dz = r (r = dx/dt / scale, J its Jacobian in z), h growing 1.3x per step
    from 1 ms to 1e8 s (a non-finite step is retried at h / 10): it follows the machine settling
    at the held inputs and turns into undamped Newton steps as h grows (valve_hydrostatic at
    20 km/h converges only this way), then damped Newton again from where it ended. ``RunError``
    when the RMS residual is still above ``tol``."""
    x = np.asarray(x_guess, dtype=float)
    n = x.size
    x1, res, steps, ok = _newton(jac, x, u, p, base, scale, tol, 40)
    if ok:
        return OperatingPoint(x1, res, steps)
    eye = np.eye(n)
    h = 1e-3
    dx, _, a, *_ = jac(x, u, p, base)
    r, res = _rms(dx, scale)
    for _ in range(max_iter):
        m = eye / h - np.asarray(a) * scale[None, :] / scale[:, None]
        try:
            dz = np.linalg.solve(m, r)
        except np.linalg.LinAlgError:
            dz = np.linalg.lstsq(m, r, rcond=1e-12)[0]
        xn = x + dz * scale
        dxn, _, an, *_ = jac(xn, u, p, base)
        rn, resn = _rms(dxn, scale)
        steps += 1
        if not (math.isfinite(resn) and np.all(np.isfinite(xn))):
            h *= 0.1
            continue
        x, a, r, res = xn, an, rn, resn
        if res <= tol:
            return OperatingPoint(x, res, steps)
        h = min(h * 1.3, 1e8)
    x, res, more, ok = _newton(jac, x, u, p, base, scale, tol, 40)
    if ok:
        return OperatingPoint(x, res, steps + more)
    raise RunError(
        f"no steady state found at this operating point: the residual |dx/dt| (RMS over the {n} scaled states) "
        f"stayed at {res:.3g} 1/s (converged means below {tol:g}); the held command may be outside what the "
        "machine can hold (stroke end, relief, friction limit)"
    )


def modal_table(a: np.ndarray, state_names: Sequence[str]) -> tuple[np.ndarray, list[str]]:
    """(eigenvalues sorted by magnitude, then by imaginary part; the dominant state of each: the
    largest participation factor |v_ki w_ik| of the right and left eigenvectors)."""
    lam, v = np.linalg.eig(a)
    w = np.linalg.inv(v)  # rows: left eigenvectors, normalised so that w v = I
    part = np.abs(v * w.T)  # part[k, i]: state k in mode i
    order = sorted(range(lam.size), key=lambda i: (round(float(abs(lam[i])), 9), float(lam[i].imag)))
    lam = lam[order]
    dominant = [state_names[int(np.argmax(part[:, i]))] for i in order]
    return lam, dominant


def eigen_rows(lam: np.ndarray, dominant: Sequence[str]) -> list[dict]:
    """eigenvalues.csv's rows: real part [1/s], imaginary part [rad/s], natural frequency
    |lambda| / 2 pi [Hz], damping ratio -Re/|lambda| (empty at lambda = 0) and the dominant state."""
    rows = []
    for e, s in zip(lam, dominant, strict=True):
        mag = abs(e)
        rows.append({
            "real_1_s": float(e.real),
            "imag_rad_s": float(e.imag),
            "frequency_Hz": mag / (2 * math.pi),
            "damping_ratio": float(-e.real / mag) if mag > 1e-12 else float("nan"),
            "dominant_state": s,
        })
    return rows


def zero_columns(a: np.ndarray, c: np.ndarray) -> list[int]:
    """States nothing depends on (their columns of A and C are zero): pure integrators."""
    return [j for j in range(a.shape[1]) if not np.any(a[:, j]) and not np.any(c[:, j])]


@dataclasses.dataclass(frozen=True)
class Linearization:
    """A linear model at an operating point (module docstring). ``A`` [n x n], ``B`` [n x m],
    ``C`` [q x n], ``D`` [q x m]; ``x0`` the operating state (SI), ``u0`` the inputs (INPUT_NAMES),
    ``y0`` the outputs there; ``dx0`` dx/dt there (0 at an equilibrium to ``residual``);
    ``eigenvalues`` of A (sorted by magnitude) with ``dominant_states``; ``operating_point``: a
    description (architecture, mechanics, how the point was found); ``quadratures``: states
    left out as pure integrators."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    y0: np.ndarray
    dx0: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    eigenvalues: np.ndarray
    dominant_states: tuple[str, ...]
    residual: float
    operating_point: dict
    quadratures: tuple[str, ...] = ()
    manifest: dict = dataclasses.field(default_factory=dict)

    def to_statespace(self) -> StateSpace:
        """The model as ``scipy.signal.StateSpace`` (deviation variables)."""
        from scipy import signal

        return signal.StateSpace(self.A, self.B, self.C, self.D)

    def eigen_table(self) -> pd.DataFrame:
        import pandas as pd

        return pd.DataFrame(eigen_rows(self.eigenvalues, self.dominant_states),
                            columns=["real_1_s", "imag_rad_s", "frequency_Hz", "damping_ratio", "dominant_state"])

    def frequency_response(self, w: np.ndarray, output: str = "articulation_deg",
                           rate_window: float | None = None) -> np.ndarray:
        """The response from ``articulation_cmd_deg`` to ``output`` at angular frequencies ``w``
        [rad/s]. With ``rate_window`` [s] the command-rate input follows the command as the
        controller's set-point differentiator makes it, (1 - exp(-s T)) / T (``solver.command_rate``;
        T -> 0: the derivative s); without, it is held (the feedback path alone)."""
        j = self.output_names.index(output)
        s = 1j * np.asarray(w, dtype=float)
        n = self.A.shape[0]
        out = np.empty(s.shape, dtype=complex)
        for k, sk in enumerate(s):
            b = self.B[:, 0].astype(complex)
            d = complex(self.D[j, 0])
            if rate_window is not None:
                g = (1.0 - np.exp(-sk * rate_window)) / rate_window if rate_window > 0 else sk
                b = b + g * self.B[:, 1]
                d = d + g * self.D[j, 1]
            out[k] = self.C[j] @ np.linalg.solve(sk * np.eye(n) - self.A, b) + d
        return out

    def write(self, dir: str | Path, overwrite: bool = False) -> Path:
        """linear.npz, eigenvalues.csv, bode.png, report.md and manifest.json, written whole
        (effcompare.rundir)."""
        from .rundir import write_folder

        return write_folder(Path(dir), self._write_files, overwrite=overwrite)

    def _write_files(self, out: Path) -> None:
        import json

        from .cases import atomic_write_csv, atomic_write_text

        tmp = out / ".linear.tmp.npz"
        np.savez(tmp, A=self.A, B=self.B, C=self.C, D=self.D, x0=self.x0, u0=self.u0,
                 state_names=np.array(self.state_names), input_names=np.array(self.input_names),
                 output_names=np.array(self.output_names), y0=self.y0, dx0=self.dx0)
        tmp.replace(out / "linear.npz")
        atomic_write_csv(out / "eigenvalues.csv", self.eigen_table())
        self._bode(out / "bode.png")
        atomic_write_text(out / "report.md", self.report_text())
        if self.manifest:
            atomic_write_text(out / "manifest.json", json.dumps(self.manifest, indent=2, default=str))

    def _bode(self, path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        w = np.logspace(-1, 3.3, 400)
        window = self.operating_point.get("rate_window_s")
        curves = [("command rate held (feedback path)", None)]
        if window is not None:
            curves.append((f"command rate from the set-point differentiator ({window * 1e3:g} ms)", window))
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
        for label, win in curves:
            h = self.frequency_response(w, "articulation_deg", win)
            ax1.semilogx(w / (2 * math.pi), 20 * np.log10(np.maximum(np.abs(h), 1e-300)), label=label)
            ax2.semilogx(w / (2 * math.pi), np.degrees(np.unwrap(np.angle(h))), label=label)
        ax1.set_ylabel("|articulation / command| [dB]")
        ax2.set_ylabel("phase [deg]")
        ax2.set_xlabel("frequency [Hz]")
        ax1.grid(True, which="both", alpha=0.3)
        ax2.grid(True, which="both", alpha=0.3)
        ax1.legend(fontsize=8)
        op = self.operating_point
        ax1.set_title(f"{op.get('architecture', '')}: articulation command to articulation angle\n"
                      f"{op.get('description', '')}", fontsize=9)
        fig.tight_layout()
        tmp = path.with_name(f".{path.name}.tmp.png")
        fig.savefig(tmp, dpi=110)
        plt.close(fig)
        tmp.replace(path)

    def report_text(self) -> str:
        op = self.operating_point
        lines = [f"# Linear model: {op.get('architecture', '')}, {op.get('description', '')}", ""]
        lines += [
            "Closed-loop linearisation: the architecture's controller is part of the model (as in the simulation), "
            "so A holds the controlled machine and the articulation command enters through B. "
            "States in SI; inputs and outputs in the units their names carry.",
            "",
            "## Operating point",
            "",
            f"- mechanics: {op.get('mechanics', '')}",
            f"- found by: {op.get('method', '')}",
            f"- residual |dx/dt| (RMS of the scaled states): {self.residual:.3g} 1/s",
        ]
        if self.quadratures:
            lines.append(f"- left out as pure integrators: {', '.join(self.quadratures)}")
        lines += ["", "| input | value |", "| --- | --- |"]
        lines += [f"| {n} | {v:.6g} |" for n, v in zip(self.input_names, self.u0, strict=True)]
        lines += ["", "| state (SI) | value |", "| --- | --- |"]
        lines += [f"| {n} | {v:.6g} |" for n, v in zip(self.state_names, self.x0, strict=True)]
        lines += ["", "| output | value |", "| --- | --- |"]
        lines += [f"| {n} | {v:.6g} |" for n, v in zip(self.output_names, self.y0, strict=True)]
        lines += ["", "## Eigenvalues", "",
                  "| real [1/s] | imag [rad/s] | frequency [Hz] | damping ratio | dominant state | mode |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for r in eigen_rows(self.eigenvalues, self.dominant_states):
            if r["imag_rad_s"] < 0:
                continue  # the conjugate of the row before
            z = "" if not math.isfinite(r["damping_ratio"]) else f"{r['damping_ratio']:.3f}"
            lines.append(f"| {r['real_1_s']:.5g} | {r['imag_rad_s']:.5g} | {r['frequency_Hz']:.4g} | {z} | "
                         f"{r['dominant_state']} | {describe_mode(r)} |")
        lines += ["", "(Complex pairs are listed once, with the positive imaginary part; eigenvalues.csv has both.)",
                  "", "Files: linear.npz (A, B, C, D, x0, u0, y0, dx0, state_names, input_names, output_names), "
                  "eigenvalues.csv, bode.png (articulation command to articulation angle).", ""]
        return "\n".join(lines)


_MODE_NAMES = {
    "p_A": "oil column (cylinder pressures) with the frame",
    "p_B": "oil column (cylinder pressures) with the frame",
    "p_LP": "low-pressure node (charge pump, relief, accumulator)",
    "spool": "swash servovalve",
    "spool_rate": "swash servovalve",
    "swash": "swash-plate loop",
    "check_lift_A": "check valve A lag",
    "check_lift_B": "check valve B lag",
    "phi": "articulation (controller loop)",
    "phi_dot": "articulation inertia",
    "tire_windup": "tire wind-up",
    "lateral_velocity": "lateral/yaw (tires)",
    "yaw_rate": "lateral/yaw (tires)",
    "p_P": "pump outlet node",
    "p_CF": "priority valve's controlled-flow node",
    "p_M": "steering unit's metering node",
    "p_LS": "load-sense line",
    "priority_spool": "priority valve spool",
    "deflection": "steering unit (spool-sleeve deflection)",
    "motor_speed": "motor speed loop",
    "compliance_deflection": "drive compliance",
}


def describe_mode(row: dict) -> str:
    """A short name of the mode after its dominant state (a zero eigenvalue: a free direction)."""
    mag = math.hypot(row["real_1_s"], row["imag_rad_s"])
    if mag < 1e-9:
        return "free direction (no restoring force: the equilibrium is a family)"
    state = row["dominant_state"]
    if state.startswith("p_") and row["imag_rad_s"] == 0.0 and mag > 1e3:
        return f"{state} node tied to a neighbour through an open valve or orifice (stiff, fast)"
    return _MODE_NAMES.get(state, state)


def linearize_at(
    arch: Architecture,
    mech: Mechanics,
    p: ParamTree,
    base: Inputs,
    u0: np.ndarray,
    x_guess: np.ndarray,
    *,
    steady: bool,
    description: dict,
) -> Linearization:
    """The linear model at ``u0`` (INPUT_NAMES): at the equilibrium near ``x_guess`` (``steady``)
    or at the state ``x_guess`` itself (a cycle's state at a time)."""
    state_names = tuple(arch.state_names) + tuple(mech.state_names)
    scale = np.asarray(tuple(arch.state_scale) + tuple(mech.state_scale), dtype=float)
    u0 = np.asarray(u0, dtype=float)
    outputs = available_outputs(arch, mech, jnp.asarray(x_guess), jnp.asarray(u0), p, base)
    jac = jacobians(arch, mech, outputs)
    if steady:
        opp = equilibrium(jac, x_guess, u0, p, base, scale)
        x0, residual = opp.x, opp.residual
        method = (f"dx/dt = 0 at the held inputs: damped Newton (pseudo-transient continuation where it stalls), "
                  f"{opp.iterations} steps")
    else:
        x0 = np.asarray(x_guess, dtype=float)
        method = "the state of the cycle's simulation at that time (not an equilibrium: dx0 = dx/dt there)"
        residual = float("nan")
    dx, y, a, b, c, d = (np.asarray(v) for v in jac(x0, u0, p, base))
    if not steady:
        residual = float(np.sqrt(np.mean((dx / scale) ** 2)))
    drop = zero_columns(a, c)
    keep = [j for j in range(a.shape[0]) if j not in drop]
    a, b, c, x0s = a[np.ix_(keep, keep)], b[keep], c[:, keep], x0[keep]
    names = tuple(state_names[j] for j in keep)
    lam, dominant = modal_table(a, names)
    return Linearization(
        A=a, B=b, C=c, D=d, x0=x0s, u0=u0, y0=y, dx0=dx[keep], state_names=names, input_names=INPUT_NAMES,
        output_names=outputs, eigenvalues=lam, dominant_states=tuple(dominant), residual=residual,
        operating_point={**description, "method": method}, quadratures=tuple(state_names[j] for j in drop),
    )


# ---------------------------------------------------------------------------- mechanics alone
def mechanics_jacobian(
    mech: Mechanics, p: ParamTree, x0: jax.Array | np.ndarray, inp: Inputs, torque0: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(A, b): the mechanics alone linearised at state ``x0`` and joint torque ``torque0``:
    dx/dt = A dx + b dT."""
    x0 = jnp.asarray(x0, dtype=float)
    t0 = jnp.asarray(float(torque0))
    a, b = _mechanics_jacobians(mech)(x0, t0, inp, p)
    return np.asarray(a), np.asarray(b)


@functools.lru_cache(maxsize=8)
def _mechanics_jacobians(mech: Mechanics) -> jax.stages.Wrapped:
    """Jitted ``(x, torque, inputs, p) -> (A, b)`` of ``mech`` (one compile per mechanics model and
    argument types: the operating point and parameters are arguments)."""

    def f(x, t, inp, p):
        return mech.derivatives(x, t, inp, p)[0]

    def both(x, t, inp, p):
        return jax.jacfwd(f, argnums=0)(x, t, inp, p), jax.jacfwd(f, argnums=1)(x, t, inp, p)

    return jax.jit(both)


def lock_joint(a: np.ndarray, b: np.ndarray, phi: int = 0, phi_dot: int = 1) -> np.ndarray:
    """A of the mechanics with the articulation joint locked (phi and phi' held at their
    operating values): the joint torque becomes the constraint reaction that holds phi'' = 0,
    dT = -(A[phi_dot, rest] . x_rest) / b[phi_dot], and the remaining states keep
    A[rest, rest] + b[rest] dT. Exact for a model whose accelerations are linear in the joint
    torque (the 3-DOF mechanics: the torque enters one generalised force only)."""
    rest = [j for j in range(a.shape[0]) if j not in (phi, phi_dot)]
    if abs(b[phi_dot]) == 0.0:
        raise ValueError("the joint torque does not reach the articulation acceleration: nothing to lock with")
    k = -a[phi_dot, rest] / b[phi_dot]
    return a[np.ix_(rest, rest)] + np.outer(b[rest], k)
