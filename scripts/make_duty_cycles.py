"""Write the duty-cycle library (duty_cycles/*.csv) beyond the paper's two maneuvers.

Every signal is a schedule of moves: at a given time it starts towards a new target along a
rate- and acceleration-limited trapezoid (``profile`` of scripts/make_paper_cycles.py: an
operator or a steer-by-wire command filter does not step a rate), then holds; the signals are
sampled every 20 ms. Articulation rates are checked against what the 18 cm^3/rev DC pump
delivers into the piston side (A, 47.78 cm^2, the slower direction) at the cycle's engine
speed, with r_j = 0.2 m (paper Tables 1-2): ideal rate [deg/s] = 18e-6 m^3/rev x n/60 /
(47.78e-4 m^2 x 0.2 m) in deg = 0.018 x n [rpm]: 14.4 deg/s at 800 rpm, 27.0 at 1500, 46.8 at
2600. The script refuses a cycle whose command needs more than 75 % of it (leakage and the
position controller's lag need the rest).

Base engine torque (drivetrain and implement, for the fuel model) and engine speed per phase
are assumptions stated in each file's header; the arithmetic behind them:
rolling resistance 0.03 x m g (4.1 t empty, 5.1 t with a 1 t bucket load) through a 70 %
efficient drivetrain, parasitics (fan, alternator, open-centre work hydraulics at standby,
converter drag) about 30 N m at 800 rpm and 45 N m at 2600 rpm; digging and lifting close to
full load (the full-load curve is architectures/data/engine_full_load_55kw.csv).

    python scripts/make_duty_cycles.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from make_paper_cycles import profile  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "duty_cycles"
DT = 0.02  # [s] sample spacing
PUMP_DEG_S_PER_RPM = 18e-6 / 60.0 / (np.pi / 4 * 0.078**2) / 0.2 * 180.0 / np.pi  # A side, ideal
PUMP_MARGIN = 0.75
GENERATOR = "written by scripts/make_duty_cycles.py"


def schedule(start, moves, rate, accel, duration, dt=DT):
    """Signal on the grid 0..duration: ``moves`` = [(t_start, target), ...], each a trapezoid
    limited to ``rate`` (units/s) and ``accel`` (units/s^2), holding between moves."""
    keys_t, keys_v = [0.0], [float(start)]
    cur, t_free = float(start), 0.0
    for t0, target in moves:
        if t0 < t_free - 1e-9:
            raise ValueError(f"move to {target} at t = {t0} s starts before the previous move ends ({t_free:.3f} s)")
        if target == cur:
            continue
        tm, am = profile([(target - cur, 0.0)], rate, accel, dt=dt / 4)
        keys_t += list(t0 + tm)
        keys_v += list(cur + am)
        cur, t_free = float(target), t0 + tm[-1]
    if t_free > duration + 1e-9:
        raise ValueError(f"the last move ends at {t_free:.3f} s, after the cycle's end {duration} s")
    keys_t.append(duration)
    keys_v.append(cur)
    t = np.round(np.arange(0.0, duration + dt / 2, dt), 9)
    kt, kv = np.asarray(keys_t), np.asarray(keys_v)
    # drop duplicate times (a move starting where a hold's key sits)
    kt, idx = np.unique(kt, return_index=True)
    return t, np.interp(t, kt, kv[idx])


def check_pump(name, t, angle, rpm):
    rate = np.abs(np.gradient(angle, t))
    limit = PUMP_MARGIN * PUMP_DEG_S_PER_RPM * rpm
    k = int(np.argmax(rate / limit))
    if rate[k] > limit[k]:
        raise ValueError(
            f"{name}: articulation rate {rate[k]:.1f} deg/s at t = {t[k]:.2f} s needs more than {PUMP_MARGIN:.0%} of "
            "the "
            f"{PUMP_DEG_S_PER_RPM * rpm[k]:.1f} deg/s the 18 cm^3/rev pump gives at {rpm[k]:.0f} rpm"
        )
    return float(np.max(rate / (PUMP_DEG_S_PER_RPM * rpm)))


def write(name, header, t, angle, speed, rpm, torque, mechanics=None):
    used = check_pump(name, t, angle, rpm)
    head = {"name": name, **header}
    if mechanics:
        head["mechanics"] = mechanics
    head["pump_check"] = (
        f"largest articulation rate is {used:.0%} of the ideal rate of the 18 cm^3/rev DC pump into the piston side at "
        f"the cycle's engine speed (limit {PUMP_MARGIN:.0%}); {GENERATOR}"
    )
    lines = [f"# {k}: {v}" for k, v in head.items()]
    lines.append("time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm,engine_base_torque_Nm")
    for row in zip(t, angle, speed, rpm, torque, strict=True):
        lines.append("{:.2f},{:.4f},{:.4f},{:.1f},{:.2f}".format(*row))
    (OUT / f"{name}.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    if mechanics == "three_dof" and np.abs(speed).min() < 1.8:
        raise ValueError(f"{name}: three_dof needs >= 1.8 km/h at every row")
    print(f"{name}: {t[-1]:.1f} s, speed {speed.min():.1f}..{speed.max():.1f} km/h, articulation "
          f"{angle.min():.1f}..{angle.max():.1f} deg, pump use {used:.0%}")


# -------------------------------------------------------------------------------- cycles
def short_loading():
    T = 30.0
    # travel speed [km/h]: rate = acceleration 3.5 km/h/s (about 1 m/s^2), corners at 8 km/h/s^2
    t, v = schedule(0.0, [
        (0.1, 5.0),     # drive at the pile face
        (2.0, 1.5),     # into the pile: traction against the pile, crowd and lift
        (5.5, 0.0),     # bucket full
        (7.0, -6.0),    # reverse out, articulating
        (9.5, 0.0),
        (12.0, 7.0),    # forward to the truck, lifting
        (15.5, 0.0),    # stop at the truck
        (21.0, -6.0),   # dumped: reverse away, articulating the other way
        (23.5, 0.0),
        (25.7, 5.0),    # back to the pile, straightening, lowering the bucket
        (28.0, 0.0),
    ], rate=3.5, accel=8.0, duration=T)
    # articulation [deg]: 20 deg/s, corners at 40 deg/s^2
    _, a = schedule(0.0, [
        (7.4, 30.0),    # while reversing from the pile
        (12.6, 5.0),    # forward to the truck, arriving with about 5 deg
        (19.0, 3.0),    # small correction at the truck, at standstill
        (21.4, -25.0),  # reversing away from the truck
        (25.9, 0.0),    # forward to the pile, straight at the face
    ], rate=20.0, accel=40.0, duration=T)
    _, n = schedule(2300.0, [(6.0, 2100.0), (11.8, 2400.0), (16.0, 1800.0), (20.8, 2000.0), (25.4, 2100.0),
                             (29.0, 2300.0)], rate=800.0, accel=3000.0, duration=T)
    _, q = schedule(140.0, [(1.8, 210.0), (5.2, 170.0), (6.8, 130.0), (11.8, 180.0), (15.5, 120.0), (17.6, 60.0),
                            (20.8, 110.0), (25.4, 100.0), (29.0, 140.0)], rate=400.0, accel=4000.0, duration=T)
    write("short_loading", {
        "source": (
            "V/Y truck-loading cycle of about 30 s (domain notes: 27-33 s, Cat and trade press): bucket fill driving "
            "straight into the pile, reversing while articulating (30 deg), forward to the truck while lifting, "
            "arriving "
            "with about 5 deg of articulation (Cat operator tips), dumping (a 2 deg correction at standstill), "
            "reversing "
            "away articulating the other way (-25 deg), forward to the pile; phase order after Filla (Volvo CE, SICFP "
            "2013) "
            "and the Cat operator tips. Travel distances about 4 m each way (tires turn at most 1-1.5 turns each way, "
            "Cat). "
            "Every number in the profile (speeds, angles, times, engine speeds and torques) is an assumption chosen to "
            "match those descriptions"
        ),
        "phases": (
            "0-5.5 s fill (5 km/h to the face, 1.5 km/h in the pile, 2300 rpm, 140 then 210 N m); 5.5-7 s breakout "
            "(170 N m); 7-12 s reverse to -6 km/h, articulate to 30 deg (2100 rpm, 130 N m); 12-17 s forward to 7 "
            "km/h, "
            "articulation to 5 deg, lifting (2400 rpm, 180 N m); 17-21 s dump at standstill (1800 rpm, 60 N m); "
            "21-25.5 s "
            "reverse to -6 km/h, articulate to -25 deg (2000 rpm, 110 N m); 25.5-30 s forward to 5 km/h, straighten, "
            "lower "
            "the bucket (2100 rpm, 100 N m)"
        ),
        "assumption": (
            "speeds, articulation angles and rates (20 deg/s, corners at 40 deg/s^2), engine speeds and base torques "
            "(traction and lifting, kept at least 20 N m under the full-load curve so steering fits) are ours"
        ),
        "fuel_check": (
            "whole-machine fuel (machine_fuel_L_per_h, default engine map) must be 6.5-14.5 L/h: the domain notes give "
            "25-28 L/h for V-loading with a Komatsu WA380, scaled by rated power 55.4/142 kW (WA380 about 142 kW: "
            "assumption) that is 9.8-10.9 L/h, widened by a third for the crude scaling; checked by "
            "tests/integration/test_cycle_library.py"
        ),
    }, t, a, v, n, q, mechanics="switching")


def lock_to_lock(name, rpm, rate, accel, torque, note):
    segs = [(0.0, 0.5), (38.0, 1.0), (-38.0, 1.0), (0.0, 0.5)]
    tp, ap = profile(segs, rate=rate, accel=accel, dt=DT / 4)
    T = float(np.ceil(tp[-1] / DT) * DT)
    t = np.round(np.arange(0.0, T + DT / 2, DT), 9)
    a = np.interp(t, tp, ap)
    one = np.ones_like(t)
    write(name, {
        "source": (
            f"lock-to-lock steering at standstill at {rpm:.0f} rpm: 0 -> +38 -> -38 -> 0 deg (2 deg short of the +-40 "
            "deg "
            "the cylinder stroke covers, as an operator stops short of the stops; articulation range +-35-45 deg, "
            "domain "
            f"notes), holds 1 s; {note}; the machine stands still on concrete (standstill tire friction of the vehicle "
            "file)"
        ),
        "assumption": (
            f"rate {rate:g} deg/s with corners at {accel:g} deg/s^2, holds, and base torque {torque:g} N m "
            "(parasitics: fan, "
            "alternator, open-centre work hydraulics at standby, converter drag) are ours"
        ),
    }, t, a, 0.0 * one, rpm * one, torque * one, mechanics="one_dof")


def steady(name, speed, angle, rpm, torque, source, hold=6.0):
    T = 1.0 + 3.0 + hold + 3.0 + 1.0
    t, a = schedule(0.0, [(1.0, angle), (4.0 + hold, 0.0)], rate=10.0, accel=30.0, duration=T)
    one = np.ones_like(t)
    write(name, {
        "source": source,
        "assumption": (
            f"articulation {angle:g} deg entered at 10 deg/s (corners at 30 deg/s^2), held {hold:g} s; engine {rpm:g} "
            "rpm; "
            f"base torque {torque:g} N m (rolling resistance 0.03 x 40 kN at {speed:g} km/h through a 70 % efficient "
            "drivetrain, plus parasitics); tire friction: the vehicle's rolling value"
        ),
    }, t, a, speed * one, rpm * one, torque * one, mechanics="three_dof")


def load_and_carry():
    T = 48.0
    t, v = schedule(0.0, [
        (0.1, 4.0), (1.8, 1.5), (4.8, 0.0),          # fill at the pile
        (6.0, -6.0), (8.4, 0.0),                      # reverse out, articulating
        (10.7, 15.0),                                 # carry, loaded, to the hopper (about 43 m)
        (21.0, 0.0),                                  # stop at the hopper
        (27.5, -7.0), (30.0, 0.0),                    # dumped: reverse and turn
        (32.6, 15.0),                                 # return empty (about 43 m)
        (42.4, 0.0),                                  # slow down at the pile
    ], rate=3.5, accel=8.0, duration=T)
    _, a = schedule(0.0, [
        (6.4, 25.0), (11.5, 0.0),                     # reverse turn out of the pile, straighten pulling away
        (15.0, 8.0), (18.0, 0.0),                     # a bend on the haul road
        (27.9, -25.0), (33.2, 0.0),                   # reverse turn at the hopper, straighten
        (38.0, -8.0), (40.5, 0.0),                    # the bend on the way back
    ], rate=15.0, accel=40.0, duration=T)
    _, n = schedule(2300.0, [(5.0, 2100.0), (10.4, 2300.0), (21.0, 1800.0), (27.3, 2100.0), (32.4, 2300.0),
                             (42.4, 2000.0)], rate=800.0, accel=3000.0, duration=T)
    _, q = schedule(140.0, [(1.6, 210.0), (4.8, 160.0), (6.0, 120.0), (10.4, 170.0), (15.4, 70.0), (21.0, 50.0),
                            (27.3, 110.0), (32.4, 150.0), (37.3, 55.0), (42.4, 60.0)],
                    rate=400.0, accel=4000.0, duration=T)
    write("load_and_carry", {
        "source": (
            "load-and-carry: bucket fill at the pile, reverse out turning, carry loaded at 15 km/h about 43 m to a "
            "hopper "
            "with one bend, dump at standstill, reverse and turn, return empty at 15 km/h with the bend; a common "
            "wheel-loader duty (no public profile is tabulated: the phase order follows the usual descriptions)"
        ),
        "assumption": (
            "every number is ours: speeds (15 km/h carry: 3rd gear of a compact loader), distances, angles (25 deg "
            "turns, "
            "8 deg bends), rates (15 deg/s, corners 40 deg/s^2), engine speeds (1800-2300 rpm) and base torques (fill "
            "210 N m; accelerating 150-170 N m; cruise 70 N m loaded, 55 N m empty: rolling resistance 0.03 m g "
            "through a "
            "70 % drivetrain plus parasitics; dump 50 N m)"
        ),
    }, t, a, v, n, q, mechanics="switching")


def main():
    short_loading()
    lock_to_lock("lock_to_lock_idle", 800.0, rate=10.0, accel=20.0, torque=30.0,
                 note="at low idle the 18 cm^3/rev pump gives 14.4 deg/s ideal into the piston side, so the rate is "
                      "slowed "
                      "to 10 deg/s (70 %: pump leakage at high pressure and low speed, controller lag)")
    lock_to_lock("lock_to_lock_rated", 2600.0, rate=30.0, accel=40.0, torque=45.0,
                 note="at rated speed the pump gives 46.8 deg/s ideal into the piston side; 30 deg/s (64 %) is a brisk "
                      "operator")
    steady("steady_turn_16kmh", 16.0, 12.0, 2200.0, 50.0,
           "steady turn at 16 km/h as on the ISO 5010 turning test course (steady 16 +-2 km/h, domain notes): 12 deg "
           "articulation, a turn of about 10 m radius at the axles (b = c = 1.06 m: R = b / tan(phi/2)), 2.0 m/s^2 "
           "lateral; the course radius is an assumption (the standard sets it from the machine)")
    steady("steady_cornering_10kmh", 10.0, 20.0, 1800.0, 40.0,
           "steady cornering at 10 km/h: 20 deg articulation, about 6.0 m radius at the axles, 1.3 m/s^2 lateral")
    steady("steady_cornering_20kmh", 20.0, 7.0, 2400.0, 60.0,
           "steady cornering at 20 km/h: 7 deg articulation, about 17 m radius at the axles, 1.8 m/s^2 lateral")
    load_and_carry()


if __name__ == "__main__":
    main()
