"""Steering cylinder(s) of a hydraulic architecture: areas, chamber volumes, force and joint torque.

Both hydraulic architectures drive the articulation joint with the same cylinder arrangement
(parameter groups ``cylinder``, ``lines``, ``friction``, ``joint``): node 1 ("A") and node 2
("B") are the two chamber sides, each with its dead volume and the hose between it and its
valve or pump. Sign: a positive extension ``s`` grows chamber A; ``ds/dphi`` < 0
(mechanics.geometry), so rod-side pressure makes a positive (left) articulation.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, NamedTuple

from ..mechanics import actuator_kinematics
from .friction import actuator_friction

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree


class CylinderMotion(NamedTuple):
    """The cylinder at one instant, from the articulation angle and rate.

    a1, a2 : effective areas of node 1 (A) and node 2 (B) [m^2]
    s, dsdphi, sdot : extension from mid-stroke [m], ds/dphi [m/rad], extension rate [m/s]
    v1, v2 : oil volumes of the two nodes (chamber, dead volume, hose) [m^3]
    v1dot, v2dot : their rates [m^3/s]
    """

    a1: Any
    a2: Any
    s: Any
    dsdphi: Any
    sdot: Any
    v1: Any
    v2: Any
    v1dot: Any
    v2dot: Any


class CylinderForce(NamedTuple):
    """hydraulic : pressure force p1 a1 - p2 a2 [N]; friction : seal friction (eq. 10) [N];
    net : hydraulic less friction [N]; joint_torque : net times ds/dphi [N m]; power : net
    times the extension rate, the power delivered to the joint [W]."""

    hydraulic: Any
    friction: Any
    net: Any
    joint_torque: Any
    power: Any


def cylinder_areas(p: ParamTree, arrangement: str) -> tuple[Any, Any]:
    """Effective areas of node 1 (A) and node 2 (B) [m^2] (``cylinder.arrangement``: ``single``
    or a cross-connected pair)."""
    c = p.cylinder
    a_piston = math.pi / 4 * c.bore**2
    a_rod = a_piston - math.pi / 4 * c.rod**2
    if arrangement == "single":
        return a_piston, a_rod
    # two cylinders cross-connected (one each side of the joint): each node joins the piston
    # side of one and the rod side of the other
    return a_piston + a_rod, a_rod + a_piston


def cylinder_motion(
    phi: Real, phi_dot: Real, p: ParamTree, *, geometry: str, arrangement: str
) -> CylinderMotion:
    """Areas, extension and node volumes at articulation ``phi`` [rad] turning at ``phi_dot``
    [rad/s]; each node holds half the stroke at mid-stroke plus ``cylinder.dead_volume`` and the
    hose ``lines.diameter`` x ``lines.length``."""
    cyl = p.cylinder
    a1, a2 = cylinder_areas(p, arrangement)
    s, dsdphi = actuator_kinematics(phi, geometry, p)
    sdot = dsdphi * phi_dot
    line_volume = math.pi / 4 * p.lines.diameter**2 * p.lines.length
    v1 = (0.5 * cyl.stroke + s) * a1 + cyl.dead_volume + line_volume
    v2 = (0.5 * cyl.stroke - s) * a2 + cyl.dead_volume + line_volume
    return CylinderMotion(a1, a2, s, dsdphi, sdot, v1, v2, a1 * sdot, -a2 * sdot)


def cylinder_force(p1: Real, p2: Real, motion: CylinderMotion, p: ParamTree) -> CylinderForce:
    """Force of the node pressures ``p1``, ``p2`` [Pa] less the seal friction, and the torque
    and power it delivers to the joint. The friction loss is ``friction * sdot`` (>= 0)."""
    f_hyd = p1 * motion.a1 - p2 * motion.a2
    f_fric = actuator_friction(motion.sdot, p)
    f_net = f_hyd - f_fric
    return CylinderForce(f_hyd, f_fric, f_net, f_net * motion.dsdphi, f_net * motion.sdot)
