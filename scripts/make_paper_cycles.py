"""Write the reference study's two maneuvers as duty-cycle files.

Each maneuver is a list of articulation targets and holds, followed with a trapezoidal rate
profile: rate limited to ``rate`` [deg/s], acceleration limited to ``accel`` [deg/s^2]
(an operator or a steer-by-wire command filter does not step the rate), sampled every 20 ms.

    python scripts/make_paper_cycles.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent.parent / "duty_cycles"


def profile(segments, rate, accel, dt=0.02):
    """segments: [(target_deg, hold_s), ...] from 0 deg; returns (t, angle)."""
    t_all, a_all = [0.0], [0.0]
    t, a = 0.0, 0.0
    for target, hold in segments:
        dist = abs(target - a)
        if dist > 0:
            t_acc = min(rate / accel, np.sqrt(dist / accel))
            v_peak = accel * t_acc
            t_cruise = max(0.0, (dist - accel * t_acc**2) / v_peak)
            total = 2 * t_acc + t_cruise
            n = max(2, int(np.ceil(total / dt)))
            for k in range(1, n + 1):
                tau = total * k / n
                if tau < t_acc:
                    s = 0.5 * accel * tau**2
                elif tau < t_acc + t_cruise:
                    s = 0.5 * accel * t_acc**2 + v_peak * (tau - t_acc)
                else:
                    r = total - tau
                    s = dist - 0.5 * accel * r**2
                t_all.append(t + tau)
                a_all.append(a + np.sign(target - a) * s)
            t += total
            a = target
        if hold > 0:
            t += hold
            t_all.append(t)
            a_all.append(a)
    return np.array(t_all), np.array(a_all)


def write(name, header, t, angle, speed, rpm, torque, friction=None):
    lines = [f"# {k}: {v}" for k, v in header.items()]
    cols = "time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm,engine_base_torque_Nm"
    if friction is not None:
        cols += ",tire_friction"
    lines.append(cols)
    for ti, ai in zip(t, angle, strict=True):
        row = f"{ti:.6f},{ai:.6f},{speed:g},{rpm:g},{torque:g}"
        if friction is not None:
            row += f",{friction:g}"
        lines.append(row)
    (OUT / f"{name}.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")


def main():
    t, a = profile([(0, 0.5), (25, 1.5), (-25, 1.5), (0, 1.5)], rate=22.0, accel=40.0)
    write(
        "static_loading",
        {
            "name": "static_loading",
            "source": "reference study section 5.1 (static maneuver: 0 -> +25 -> -25 -> 0 deg at standstill, 1500 rpm, "
                      "proportional position control). Rates and holds are ours (the paper plots but does not tabulate "
                      "them); written by scripts/make_paper_cycles.py",
            "mechanics": "one_dof",
            "ramps": "22 deg/s, corners rounded at 40 deg/s^2. The 18 cm^3/rev pump at 1500 rpm delivers 27.0 L/min "
                     "ideal: 27.0 deg/s when it fills the piston side (A, 47.78 cm^2, articulation to the right) and "
                     "32.4 deg/s when it fills the rod side (B, 39.74 cm^2, to the left); with about 5 % leakage the "
                     "slower direction is about 25.6 deg/s, so 22 deg/s leaves a margin of about 14 %",
            "engine_base_torque": "0 (standstill steering test: no traction, no lifting; machine fuel is the engine's "
                                  "own friction plus steering)",
        },
        t, a, 0, 1500, 0,
    )
    t, a = profile([(0, 1.0), (9, 1.0), (-9, 1.0), (0, 2.0)], rate=15.0, accel=75.0)
    write(
        "lane_change_20kmh",
        {
            "name": "lane_change_20kmh",
            "source": "reference study section 5.2 (dynamic maneuver: +-9 deg articulation at 20 km/h, 1500 rpm, "
                      "proportional position control). Rate (15 deg/s, corners at 75 deg/s^2) and holds (1.0 s) are "
                      "ours (assumption): equal holds at +9 and -9 deg bring the heading back, as a lane change does; "
                      "written by scripts/make_paper_cycles.py",
            "mechanics": "three_dof",
            "tire_friction": "0.45 while rolling (the paper: lower than at standstill; the value is an assumption)",
            "engine_base_torque": "60 N m (assumption: rolling resistance 0.03 x 40 kN at 20 km/h through a 70 % "
                                  "efficient drivetrain)",
        },
        t, a, 20, 1500, 60, friction=0.45,
    )


if __name__ == "__main__":
    main()
