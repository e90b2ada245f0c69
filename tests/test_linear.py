"""The linear model (effcompare/linear.py, ``ec.linearize``, ``effcompare linearize``).

(a) the 3-DOF travelling mechanics with the joint locked against the rigid bicycle model derived
here by Newton-Euler (independent of the mechanics' Kane formulation); (b) the linear model's
step response against the nonlinear simulation; (c) dc_pump's oil-column mode against the hand
formula; (d) the command line's files and its bad-input exits.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import effcompare as ec
from effcompare import linear
from effcompare.mechanics import Inputs, Travelling
from effcompare.mechanics.base import axle_loads
from effcompare.mechanics.travelling import _rolling

# dc_pump's hand-set controller (control.schedule = "fixed"). The tuned default's feedforward takes
# the area of the side whose pressure is higher (a smooth switch on the load pressure's sign), and
# at a hold the load pressure is near zero: its linear model holds for far smaller steps than the
# 0.02 deg below (at 0.02 deg its simulation peaks at 1.31 of the step against the linear model's 1.19)
HAND_SET = {"control.schedule": "fixed"}


def _inputs(speed: float, mu: float) -> Inputs:
    z = np.float64(0.0)
    return Inputs(t=z, articulation_cmd=z, articulation_cmd_rate=z, speed=np.float64(speed), acceleration=z,
                  engine_speed=np.float64(157.0), base_torque=z, tire_friction=np.float64(mu), mechanics=0)


def _bicycle_eigenvalues(p, u: float) -> np.ndarray:
    """The articulated loader with its joint locked straight is one rigid body: mass m = m_f +
    m_r, its CG x_g = -m_r (b + c) / m ahead of the front CG (behind it), yaw inertia about that
    CG by the parallel-axis rule; axles l_f = a - x_g ahead and l_r = b + c + d + x_g behind it.
    Linear tires (the friction-bounded law's slope at zero slip): F_y = -C alpha with C = N
    cornering coefficient, aligning moments M_z = -(trail) F_y, trail = aligning / cornering.
    Slip angles over the rolling speed U = sqrt(u^2 + 0.05^2) that the mechanics use (exactly
    u above walking pace but 4e-5 relative at 20 km/h, more than the 1e-6 checked):

        m (v_g' + u r) = F_yf + F_yr
        I_g r'         = l_f F_yf - l_r F_yr + M_zf + M_zr
        alpha_f = (v_g + l_f r) / U,   alpha_r = (v_g - l_r r) / U
    """
    v, t = p.vehicle, p.tires
    mf, mr = float(v.mass_front), float(v.mass_rear)
    m = mf + mr
    x_g = -mr * (float(v.b) + float(v.c)) / m
    i_g = float(v.inertia_front) + float(v.inertia_rear) + mf * x_g**2 + mr * (float(v.b) + float(v.c) + x_g) ** 2
    lf = float(v.a) - x_g
    lr = float(v.b) + float(v.c) + float(v.d) + x_g
    n_f, n_r = (float(n) for n in axle_loads(p))
    cf, cr = n_f * float(t.cornering_front), n_r * float(t.cornering_rear)
    tf, tr = float(t.aligning_front) / float(t.cornering_front), float(t.aligning_rear) / float(t.cornering_rear)
    big_u = float(_rolling(u))
    # F_yf = -cf (v + lf r)/U, F_yr = -cr (v - lr r)/U; moments of the forces and aligning moments
    a11 = -(cf + cr) / (m * big_u)
    a12 = -(cf * lf - cr * lr) / (m * big_u) - u
    a21 = (-(cf * lf - cr * lr) + (tf * cf + tr * cr)) / (i_g * big_u)
    a22 = (-(cf * lf**2 + cr * lr**2) + (tf * cf * lf - tr * cr * lr)) / (i_g * big_u)
    tr_a, det = a11 + a22, a11 * a22 - a12 * a21
    disc = complex(tr_a * tr_a / 4.0 - det)
    root = disc**0.5
    return np.array([tr_a / 2.0 - root, tr_a / 2.0 + root])


@pytest.mark.parametrize("speed_kmh", [5.0, 20.0])
def test_locked_joint_matches_rigid_bicycle(dc_pump, speed_kmh):
    """The joint locked by eliminating phi and phi' (``linear.lock_joint``: the joint torque
    becomes the reaction that holds phi'' = 0) leaves the rigid body's lateral/yaw model."""
    _, ps = dc_pump
    p = ps.tree()
    u = speed_kmh / 3.6
    mech = Travelling()
    a, b = linear.mechanics_jacobian(mech, p, np.zeros(4), _inputs(u, float(p.tires.friction_travel)))
    locked = linear.lock_joint(a, b)
    got = np.sort_complex(np.linalg.eigvals(locked))
    want = np.sort_complex(_bicycle_eigenvalues(p, u))
    print(f"{speed_kmh} km/h: locked {got}, bicycle {want}")
    np.testing.assert_allclose(got, want, rtol=1e-6)


@pytest.fixture(scope="module")
def standstill():
    return ec.linearize("dc_pump", speed_kmh=0, articulation_deg=0)


def test_standstill_model_and_api(standstill):
    lin = standstill
    n, m, q = len(lin.state_names), len(lin.input_names), len(lin.output_names)
    assert lin.A.shape == (n, n) and lin.B.shape == (n, m) and lin.C.shape == (q, n) and lin.D.shape == (q, m)
    assert lin.residual < 1e-9
    assert lin.quadratures == ()  # no architecture state is a pure integrator
    assert {"articulation_deg", "actuator_force_N", "p_A_bar", "p_B_bar"} <= set(lin.output_names)
    assert lin.input_names[:4] == ("articulation_cmd_deg", "articulation_cmd_rate_deg_s", "speed_kmh",
                                   "engine_speed_rpm")
    from scipy import signal

    ss = lin.to_statespace()
    assert isinstance(ss, signal.StateSpace)
    np.testing.assert_array_equal(ss.A, lin.A)
    np.testing.assert_array_equal(ss.D, lin.D)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(ss.A)), np.sort_complex(lin.eigenvalues),
                               rtol=1e-9, atol=1e-9)
    # closed loop: stable, except the standstill tire wind-up's free direction (the frame at rest
    # with its tires unwound anywhere: phi - z is conserved while the patch is elastic)
    assert np.all(lin.eigenvalues.real < 1e-9)
    assert np.sum(np.abs(lin.eigenvalues) < 1e-9) == 1


def test_hydraulic_mode_matches_hand_formula():
    """The oil-column mode against the hand formula omega = sqrt(k_oil r^2 / J), J = I_f + m_f b^2,
    with the tires' wind-up stiffness and every damper taken out (the tire spring would add
    k_t = N_f mu wb/2 / z_max to k_oil r^2; Coulomb friction linearises at rest to its rounding
    slope, a 3.4e4 N m s/rad damper).

    k_oil = K (A_A^2 / V_A + A_B^2 / V_B) counts both sides as closed volumes. At this hold one
    side is not: its pilot-operated check valve stands open to the low-pressure node (its pressure
    row of A follows p_LP at 45,000 1/s), and the low-pressure node with its accumulator is soft,
    so only the closed side's column is stiff: k_oil = K A_B^2 / V_B, 19.3 rad/s where both sides
    would give 29.0."""
    sets = {"tires.friction_standstill": "1e-9", "friction.coulomb": "0", "friction.static_extra": "0",
            "friction.viscous": "0", "joint.damping": "0", "tires.lateral_damping": "0", **HAND_SET}
    # the hand-set controller: with every damper out, the tuned one's high-pass pressure feedback and
    # load-pressure switch leave no equilibrium the Newton solve converges on at this hold
    lin = ec.linearize("dc_pump", overrides=sets)
    from effcompare.architectures.registry import as_architecture

    _, ps = as_architecture("dc_pump")
    p = ps.tree()
    cyl = p.cylinder
    area = {"p_A": math.pi / 4 * float(cyl.bore) ** 2}
    area["p_B"] = area["p_A"] - math.pi / 4 * float(cyl.rod) ** 2
    line = math.pi / 4 * float(p.lines.diameter) ** 2 * float(p.lines.length)
    volume = {k: 0.5 * float(cyl.stroke) * a + float(cyl.dead_volume) + line for k, a in area.items()}
    n = lin.state_names
    # a side whose pressure follows p_LP within a millisecond has its check valve open
    open_sides = [k for k in ("p_A", "p_B") if lin.A[n.index(k), n.index("p_LP")] > 1e3]
    assert open_sides == ["p_A"], lin.A[:, n.index("p_LP")]
    bulk = float(p.fluid.bulk_modulus)
    k_closed = bulk * area["p_B"] ** 2 / volume["p_B"]
    k_both = bulk * sum(area[k] ** 2 / volume[k] for k in area)
    r = float(p.joint.arm)
    inertia = float(p.vehicle.inertia_front) + float(p.vehicle.mass_front) * float(p.vehicle.b) ** 2
    omega = math.sqrt(k_closed * r * r / inertia)
    osc = [e for e, s in zip(lin.eigenvalues, lin.dominant_states, strict=True)
           if e.imag > 0 and s in ("phi_dot", "phi", "p_A", "p_B")]
    assert osc, lin.eigen_table()
    got = min(osc, key=lambda e: abs(abs(e) - omega))
    # the oil column and the frame alone: the rows and columns of p_A, p_B, phi, phi' of A
    sub = [n.index(k) for k in ("p_A", "p_B", "phi", "phi_dot")]
    alone = max(np.linalg.eigvals(lin.A[np.ix_(sub, sub)]), key=lambda e: e.imag)
    print(f"hand formula {omega:.3f} rad/s (both sides closed: {math.sqrt(k_both * r * r / inertia):.3f}); "
          f"oil column and frame alone {abs(alone):.3f} rad/s; closed loop {abs(got):.3f} rad/s, damping ratio "
          f"{-got.real / abs(got):.3f}")
    assert abs(abs(alone) - omega) / omega < 0.01  # measured 0.06 %
    # the closed loop: the swash-plate servo and the articulation feedback couple in and lower the
    # mode (measured 3.3 % below the hand formula)
    assert abs(abs(got) - omega) / omega < 0.05


# the engine at the held speed, as the step response's and the settled run's simulations hold it
# (the linear model takes the engine speed as an input either way): one architecture, so the
# linearisations of this file share one compiled Jacobian
PRESCRIBED = {"engine.governor": "prescribed", **HAND_SET}


@pytest.fixture(scope="module")
def travelling():
    return ec.linearize("dc_pump", speed_kmh=20.0, overrides=PRESCRIBED)


def test_step_response_matches_simulation(travelling):
    """A small articulation-command step at 20 km/h: the linear model (inputs: the command and
    the controller's windowed command rate, as the simulation's ``command_rate`` makes them)
    against the nonlinear simulation, both as deviations (the simulation's drift from its
    not-yet-settled start is removed by a run of the same program without the step).

    The step is 0.02 deg: the circuit at the hold is piecewise smooth (the low side's
    pilot-operated check valve stands open to the low-pressure node, and the command-rate kick
    of a step moves it), and from about 0.1 deg the simulation's overshoot is twice the linear
    model's (measured: peak 1.99 x the step at 0.1 deg, 2.02 x at 0.5 deg, against 1.22 x),
    while both settle to the same angle. Bounds: the largest difference over the response within
    10 % of the step (the fast rise, 0.1 s, where a small timing difference shows; measured
    7.6 %), the peak within 2 % and the end within 1 % (measured 0.2 % and 0.05 %)."""
    import pandas as pd
    from scipy import signal

    from effcompare import cases, solver
    from effcompare.cycles import cycle_from_frame

    speed, amp, t_step, t_end = 20.0, 0.02, 1.5, 3.0
    lin = travelling

    def cycle(a):
        t = np.array([0.0, t_step, t_step + 1e-3, t_end])
        frame = pd.DataFrame({"time_s": t, "articulation_cmd_deg": [0.0, 0.0, a, a], "speed_kmh": speed,
                              "engine_speed_rpm": 1500.0})
        return cycle_from_frame(frame, name=f"step_{a:g}", source="test: a held command, then a step"), t

    (hold, _), (step, t_rows) = cycle(0.0), cycle(amp)
    # the engine at the cycle's speed, as the linear model holds it (engine speed is its input)
    case = cases.resolve_case("dc_pump", step, PRESCRIBED)
    p = case.paramset.tree()
    outs = solver.run_cycles(case.arch, case.mechanics, p, [hold, step], solver.SolverOptions(rtol=1e-5, atol=1e-5))
    ts = np.asarray(outs[1]["series"]["time_s"])
    d_sim = np.asarray(outs[1]["series"]["articulation_deg"]) - np.interp(
        ts, np.asarray(outs[0]["series"]["time_s"]), np.asarray(outs[0]["series"]["articulation_deg"]))
    window = float(p["control.rate_window"])
    tf = np.linspace(0.0, t_end, 30001)

    def cmd(x):
        return np.interp(x, t_rows, [0.0, 0.0, amp, amp], left=0.0)

    u = np.zeros((tf.size, len(lin.input_names)))
    u[:, 0] = cmd(tf)
    u[:, 1] = (cmd(tf) - cmd(tf - window)) / window
    _, y, _ = signal.lsim(lin.to_statespace(), u, tf)
    d_lin = np.interp(ts, tf, y[:, lin.output_names.index("articulation_deg")])
    after = ts >= t_step
    worst = float(np.max(np.abs(d_sim[after] - d_lin[after]))) / amp
    peak_sim, peak_lin = float(np.max(d_sim)) / amp, float(np.max(d_lin)) / amp
    print(f"step {amp} deg: largest difference {worst:.3%} of the step; peak {peak_sim:.4f} (simulation) "
          f"{peak_lin:.4f} (linear); end {d_sim[-1] / amp:.4f} {d_lin[-1] / amp:.4f}")
    assert worst < 0.10
    assert abs(peak_sim - peak_lin) / peak_lin < 0.02
    assert abs(d_sim[-1] - d_lin[-1]) / amp < 0.01


def test_cli_writes_files_and_refuses_bad_input(tmp_path, capsys, standstill):
    from effcompare.cli import main

    out = tmp_path / "lin"
    assert main(["linearize", "-a", "dc_pump", "--speed", "0", "--articulation", "0", "-o", str(out)]) == 0
    written = {f.name for f in out.iterdir()}
    assert {"linear.npz", "eigenvalues.csv", "bode.png", "report.md", "manifest.json"} <= written
    z = np.load(out / "linear.npz")
    for key in ("A", "B", "C", "D", "x0", "u0", "state_names", "input_names", "output_names"):
        assert key in z.files, key
    np.testing.assert_allclose(z["A"], standstill.A, rtol=1e-9, atol=1e-9)
    assert list(z["state_names"]) == list(standstill.state_names)
    import pandas as pd

    eig = pd.read_csv(out / "eigenvalues.csv")
    assert list(eig.columns) == ["real_1_s", "imag_rad_s", "frequency_Hz", "damping_ratio", "dominant_state"]
    assert len(eig) == len(standstill.state_names)
    assert "Eigenvalues" in (out / "report.md").read_text()
    capsys.readouterr()
    for argv, word in ((["linearize", "-a", "no_such_arch"], "no_such_arch"),
                       (["linearize", "-a", "dc_pump", "-c", "static_loading", "--at", "1e4"], "--at"),
                       (["linearize", "-a", "dc_pump", "--articulation", "90"], "--articulation"),
                       (["linearize", "-a", "dc_pump", "--at", "1"], "--at")):
        assert main(argv + ["-o", str(tmp_path / "bad")]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("effcompare: error:") and word in err and "Traceback" not in err, err
        assert len(err.splitlines()) == 1, err


def test_state_of_a_settled_run_is_the_held_equilibrium(travelling):
    """``cycle=``/``at=``: the state of a run held at 0 deg and 20 km/h for 5 s (the slowest mode,
    -2.7 1/s, has decayed to 1e-6) is the held command's equilibrium, and its linear model the
    same to the simulation's tolerance."""
    import pandas as pd

    frame = pd.DataFrame({"time_s": [0.0, 5.0], "articulation_cmd_deg": 0.0, "speed_kmh": 20.0,
                          "engine_speed_rpm": 1500.0})
    frame.attrs.update(name="hold_20kmh", source="test: a held command")
    # the cycle's speed as given: a governed engine droops a little under the standby load, and the
    # model at the run's state is then that of the drooped speed, not the held 1500 rpm
    lin = ec.linearize("dc_pump", cycle=frame, at=5.0, overrides=PRESCRIBED)
    assert lin.operating_point["mechanics"] == "three_dof"
    np.testing.assert_allclose(lin.u0, travelling.u0)
    from effcompare.architectures.registry import as_architecture
    from effcompare.mechanics import MODELS

    scale = np.array([*as_architecture("dc_pump")[0].state_scale, *MODELS["three_dof"].state_scale])
    print("state difference / scale:", np.abs(lin.x0 - travelling.x0) / scale, "residual", lin.residual)
    assert np.all(np.abs(lin.x0 - travelling.x0) / scale < 1e-5)  # measured below 2e-8
    np.testing.assert_allclose(np.sort_complex(lin.eigenvalues), np.sort_complex(travelling.eigenvalues), rtol=1e-4)


def test_the_governed_engine_gives_the_prescribed_linear_model(travelling):
    """The linear model takes the engine speed as an input, so a governed engine (the default)
    and a prescribed one linearise to the same model at the same held point (the tolerances of
    the settled-run test above: the operating points are each found to the Newton tolerance)."""
    from effcompare.architectures.registry import as_architecture
    from effcompare.mechanics import MODELS

    governed = ec.linearize("dc_pump", speed_kmh=20.0, overrides=HAND_SET)
    assert governed.state_names == travelling.state_names and governed.input_names == travelling.input_names
    np.testing.assert_allclose(governed.u0, travelling.u0)
    scale = np.array([*as_architecture("dc_pump")[0].state_scale, *MODELS["three_dof"].state_scale])
    print("state difference / scale:", np.abs(governed.x0 - travelling.x0) / scale)
    for name in ("A", "B"):  # equal to rounding (measured: equal)
        ref = getattr(travelling, name)
        np.testing.assert_allclose(getattr(governed, name), ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref)),
                                   err_msg=name)
    assert np.all(np.abs(governed.x0 - travelling.x0) / scale < 1e-5)
    np.testing.assert_allclose(np.sort_complex(governed.eigenvalues), np.sort_complex(travelling.eigenvalues),
                               rtol=1e-4)
