"""Variable pump/motor on a fitted loss map (paper section 3.1.1, eq. 1-4).

The DC pump and the load-sensing pump of the valve-controlled baseline are the same law: the
ideal flow ``beta D omega`` less a leakage ``g dp`` from the high to the low port, the ideal
torque ``beta D dp`` plus a torque loss that opposes rotation in every quadrant, both from the
map's polynomial (:mod:`.loss_map`) scaled by ``D / D_ref`` (losses scale with size:
assumption). The leakage conductance ``g = Q_s / dp`` is the flow-loss polynomial divided by
``dp_hat``: every term has a power of ``|dp|`` >= 1, so ``g`` is finite at zero pressure.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .loss_map import LossMap, LossPolynomial, eval_loss_polynomial, fit_loss_polynomial, load_loss_map
from .smooth import sabs, spos


class PumpFlows(NamedTuple):
    """flow : delivered into the high-pressure port [m^3/s]; port_dp : pressure difference across
    the ports [Pa]; torque : shaft torque [N m]; loss_volumetric : ``g port_dp^2`` [W], >= 0;
    loss_torque : torque loss times speed [W], >= 0; conductance : leakage ``g`` [m^3/(s Pa)]."""

    flow: Any
    port_dp: Any
    torque: Any
    loss_volumetric: Any
    loss_torque: Any
    conductance: Any


@dataclass(frozen=True, eq=False)
class LossMapPump:
    """A loss map, its fitted polynomial and the leakage-conductance terms derived from it."""

    loss_map: LossMap
    poly: LossPolynomial
    g_exponents: np.ndarray
    g_coeffs: np.ndarray

    @classmethod
    def from_map(cls, loss_map: LossMap) -> LossMapPump:
        poly = fit_loss_polynomial(loss_map)
        keep = poly.exponents[:, 2] >= 1
        return cls(loss_map, poly, poly.exponents[keep] - [0, 0, 1], poly.coeffs_flow[keep])

    @classmethod
    def from_file(cls, path: str | Path) -> LossMapPump:
        """Read and fit the map ``path`` (InputError naming the file where it does not fit)."""
        return cls.from_map(load_loss_map(path))

    def __call__(self, beta, omega, dp, *, displacement, loss_scale=None, line_resistance=None) -> PumpFlows:
        """The pump at swash fraction ``beta``, shaft speed ``omega`` [rad/s] and pressure
        difference ``dp`` [Pa] between the nodes it delivers into and draws from.

        ``displacement`` [m^3/rad]; ``loss_scale`` multiplies the map's losses (a traced factor:
        their uncertainty; None: 1). ``line_resistance`` R [Pa s/m^3]: a laminar hose on each
        port, so the ports see ``dp + 2 R Q`` with Q the delivered flow, solved exactly for the
        leakage taken at the port pressure (no algebraic loop); None: the ports are the nodes.
        """
        lp = self.poly
        scale = displacement / lp.displacement_ref_m3_rad  # losses scale with size (assumption)
        if loss_scale is not None:
            scale = scale * loss_scale
        beta_abs = sabs(beta, 1e-3)
        w_hat = omega / lp.speed_ref_rad_s
        q_ideal = beta * displacement * omega
        if line_resistance is None:
            dp_hat = sabs(dp, 1e4) / lp.dp_ref_Pa
        else:
            dp_hat = sabs(dp + 2.0 * line_resistance * q_ideal, 1e4) / lp.dp_ref_Pa
        g_poly = eval_loss_polynomial(self.g_exponents, self.g_coeffs, beta_abs, w_hat, dp_hat)
        g = scale * spos(g_poly, 1e-9) / lp.dp_ref_Pa  # [m^3/(s Pa)] >= 0
        if line_resistance is None:
            port_dp = dp
        else:
            # port_dp = dp + 2 R Q with Q = q_ideal - g port_dp
            port_dp = (dp + 2.0 * line_resistance * q_ideal) / (1.0 + 2.0 * line_resistance * g)
            dp_hat = sabs(port_dp, 1e4) / lp.dp_ref_Pa
        t_poly = eval_loss_polynomial(lp.exponents, lp.coeffs_torque, beta_abs, w_hat, dp_hat)
        t_loss = scale * spos(t_poly, 1e-3)  # opposes rotation in every quadrant
        q = q_ideal - g * port_dp
        torque = beta * displacement * port_dp + t_loss
        return PumpFlows(q, port_dp, torque, g * port_dp**2, t_loss * omega, g)
