"""Circulation CBF (Gonçalves et al.), the baseline ``circulation_cbf`` of Table 1.

Source formulation: alongside each CBF row, a circulation inequality
(Omega grad h)^T u >= beta (1 - h / d_beta) while h < d_beta, with a *fixed* rotation
Omega: the robot always turns round an obstacle the same way, whatever the obstacle does
or where the goal lies (the paper's criticism: "the resulting path tends to be
unnecessarily cumbersome").

What we had to choose for a 9-input mobile manipulator:

- base: Omega rotates grad h_b by +90 degrees in the (v, omega) plane, signed so that the
  base circulates counter-clockwise (in W) round every obstacle: the fixed direction;
- arm: Omega is a fixed skew-symmetric map on the arm joints, 2x2 rotations pairing
  (q1, q2), (q3, q4), (q5, q6) (q7 left out), applied to the arm part of grad h_m;
- rows are "soft" exactly when the ACI rows are (ControllerConfig.aci_soft_weight), and
  are dropped by the same fallbacks, so that the comparison with SEWB is like for like.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from sewb_drake.control import aci
from sewb_drake.control.constraints import Rows, Tick
from sewb_drake.model.robot import NU
from sewb_drake.scene.scenario import ControllerConfig

_EPS = 1e-6
LOOKAHEAD_M = 0.35  # control point ahead of the axle for the circulation sense [m]


def arm_rotation() -> np.ndarray:
    """The fixed skew-symmetric Omega (9 x 9) acting on the arm joints."""
    omega = np.zeros((NU, NU))
    for a in (2, 4, 6):
        omega[a, a + 1], omega[a + 1, a] = -1.0, 1.0
    return omega


@dc.dataclass(frozen=True)
class BaseCirculation:
    config: ControllerConfig

    def compute_qp_inequalities(self, tick: Tick) -> Rows:
        c = self.config
        rows, rhs = [], []
        kin = tick.kin
        p_control = kin.p_axle + LOOKAHEAD_M * kin.heading
        for b in tick.barriers.base:
            if b.h >= c.circulation_distance:
                continue
            g = b.grad[:2]
            if float(np.linalg.norm(g)) < _EPS:
                continue
            perp = np.array([-g[1], g[0]])  # Omega grad h, |.| = |grad h|
            sense = aci.circulation_sense(perp, kin.phi, p_control, b.p_WO, LOOKAHEAD_M)
            row = np.zeros(NU)
            row[:2] = perp if sense >= 0 else -perp  # counter-clockwise in W, always
            rows.append(row)
            rhs.append(c.circulation_gain * (1 - b.h / c.circulation_distance))
        return Rows(np.array(rows).reshape(-1, NU), np.array(rhs), "base_circulation")


@dc.dataclass(frozen=True)
class ArmCirculation:
    config: ControllerConfig
    omega: np.ndarray = dc.field(default_factory=arm_rotation)

    def compute_qp_inequalities(self, tick: Tick) -> Rows:
        c = self.config
        arm = tick.barriers.arm
        # h_m is a half squared distance: compare it with d_beta in the same units.
        d_beta = 0.5 * c.circulation_distance**2
        if arm is None or arm.h >= d_beta:
            return Rows.empty("arm_circulation")
        row = self.omega @ arm.grad
        if float(np.linalg.norm(row)) < _EPS:
            return Rows.empty("arm_circulation")
        return Rows(row[None, :], np.array([c.circulation_gain * (1 - arm.h / d_beta)]),
                    "arm_circulation")
