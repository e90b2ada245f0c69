"""The columns of ``summary.csv`` and ``mix.csv`` (docs/results-contract.md), declared once.

The simulation writes them (effcompare/cases.py) and the report reads them (effcompare/report/):
this module imports neither the solver nor JAX, so a run folder loads without either.
"""

from __future__ import annotations

from .energy import LOSS_COLUMNS

SUMMARY_COLUMNS = (
    "architecture",
    "cycle",
    "variant",
    "status",
    "reason",
    "duration_s",
    "shaft_energy_J",
    "actuator_work_J",
    *LOSS_COLUMNS,
    "stored_energy_change_J",
    "balance_residual_J",
    "fuel_g",
    "fuel_L",
    "machine_fuel_g",
    "steering_efficiency",
    "tracking_rms_deg",
    "tracking_max_deg",
    "peak_pressure_bar",
    "min_low_pressure_bar",
    "peak_shaft_power_W",
)
# extensions (the contract allows more columns)
EXTRA_COLUMNS = (
    "balance_residual_rel",
    "fuel_L_per_h",
    "peak_motor_current_A",
    "peak_bus_power_W",
    "machine_fuel_L_per_h",  # the whole machine (base load + steering), litres per hour of the cycle
    "engine_overload_Nm",  # largest base + steering torque above the engine's full-load torque; 0 if never
    "engine_torque_margin_Nm",  # smallest full-load torque minus base + steering torque (< 0: overloaded)
    "solver_steps",  # accepted integrator steps over the cycle
    "solver_rejected_steps",  # adaptive: steps rejected by the error control (0 at a fixed step)
    "solver_min_step_s",  # smallest accepted step
    "solver_lu_rejections",  # adaptive, batch-vectorised solve: steps retried because a solve failed its residual check
    "peak_motor_voltage_V",  # electric: largest motor terminal voltage (back-EMF + resistive drop)
    "margin",  # smallest normalised slack over the architecture's limits (> 0 feasible; limits.py)
    "limit",  # the limit that margin is measured against
    "engine_speed_min_rpm",  # lowest engine speed over the cycle (prescribed: the cycle's lowest)
    "engine_droop_max_pct",  # governed engine: largest speed droop below the governor's set point [%]; else empty
    "engine_brake_energy_J",  # governed engine: its brake work (base load + steering + kinetic energy change)
    "engine_base_work_J",  # governed engine: the base load's work at the actual speed
    "engine_kinetic_energy_change_J",  # governed engine: J (omega_end^2 - omega_start^2) / 2
    "engine_balance_residual_J",  # governed engine: brake - base work - shaft energy - kinetic energy change
    "shaft_energy_saving_pct",  # compare: shaft energy saved against the baseline architecture on this cycle [%]
    "fuel_saving_pct",  # compare: steering fuel (fuel_g) saved against the baseline [%]
    "machine_fuel_saving_pct",  # compare: whole-machine fuel (machine_fuel_g) saved against the baseline [%]
    "saving_baseline",  # compare: the architecture the savings are measured against (empty: none)
)
MIX_COLUMNS = (*SUMMARY_COLUMNS, *EXTRA_COLUMNS, "weights")

# the values of the status column
STATUSES = ("ok", "infeasible", "failed")
# a summary the report can use has at least these
REQUIRED_COLUMNS = ("architecture", "cycle", "status")
# columns that hold text; every other column but ``variant`` (a whole number) holds a number or is empty
TEXT_COLUMNS = ("architecture", "cycle", "status", "reason", "limit", "saving_baseline", "weights")
NUMERIC_COLUMNS = tuple(c for c in (*SUMMARY_COLUMNS, *EXTRA_COLUMNS) if c not in TEXT_COLUMNS and c != "variant")
