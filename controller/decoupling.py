"""Cable decoupling between motor and joint space (dissertation chapter 3, eq. 3.1-3.13).

Torque: tau_J = D^tau tau_M (eq. 3.10). Position: theta_M = D^P theta_J with D^P = (D^tau)^T
(section 3.3; it follows from power balance tau_J . dtheta_J = tau_M . dtheta_M).

Entry (i, j) of D^tau, joint i and cable/motor j of the same coupled group (1-4, 5, 6-7):
    D^tau_ij = s_ij eta_j (r^P_ij + c_j) / (r^C_j + c_j) / (gamma_i if i == j else 1)
with s the routing direction, eta the gear ratio, r^P the pulley and r^C the capstan radius and
c_j the radius of cable j (every radius "plus the cable that is around it", eq. 3.1, 3.2).

Reproducing the printed matrix (section 3.3): every entry agrees within 0.005 except (6, 7).
The printed 26.61 cannot come from table A.3: cable 7 runs over a 23.4 mm pulley on joint 6
(same as cable 6's own), giving 5.8 * 23.775 / 5.0935 = 27.07, the value of (6, 6); 26.61 would
need an effective pulley radius of 22.99 mm. The printed inverse (row 6: 0.0369, 0.0363) was
taken from the printed 26.61. The code uses the value computed from the table (27.07): the
differential wrist pair then has equal and opposite coupling, as its symmetric pulleys imply.
"""

from __future__ import annotations

import numpy as np

from controller import validate
from controller.errors import InputError
from controller.model import N_JOINTS, Arm, CableConstants

# Section 3.3 as printed (for tests and docs only; the code computes its own).
PRINTED_TORQUE_COUPLING = np.array([
    [12.04, -3.26, -3.41, 4.10, 0, 0, 0],
    [0, 11.75, -3.41, 4.10, 0, 0, 0],
    [0, 0, -9.44, 11.41, 0, 0, 0],
    [0, 0, 0, -13.40, 0, 0, 0],
    [0, 0, 0, 0, 30.33, 0, 0],
    [0, 0, 0, 0, 0, 27.07, 26.61],
    [0, 0, 0, 0, 0, 0, -27.07],
])
PRINTED_TORQUE_COUPLING_INVERSE = np.array([
    [.0831, .0231, .0383, .0001, 0, 0, 0],
    [0, .0851, -.0307, -.0001, 0, 0, 0],
    [0, 0, -.1059, -.0902, 0, 0, 0],
    [0, 0, 0, -.0746, 0, 0, 0],
    [0, 0, 0, 0, .0330, 0, 0],
    [0, 0, 0, 0, 0, .0369, 0.0363],
    [0, 0, 0, 0, 0, 0, -.0369],
])
# Entries of the printed matrix that table A.3 cannot reproduce (0-based), see the docstring.
UNREPRODUCIBLE_ENTRIES = ((5, 6),)


def coupling_from_cables(cables: CableConstants) -> np.ndarray:
    """Eq. 3.10: the upper-triangular 7x7 D^tau from the cable constants of table A.3."""
    d = np.zeros((N_JOINTS, N_JOINTS))
    for j in range(N_JOINTS):
        c = cables.cable_radius_mm[j]
        capstan = cables.capstan_radius_mm[j] + c
        for joint, radius in cables.pulley_radius_mm[j].items():
            i = joint - 1
            value = cables.routing[j][joint] * cables.gear_ratio[j] * (radius + c) / capstan
            if i == j:
                value /= cables.reduction[i]
            d[i, j] = value
    return d


def torque_coupling(a: Arm) -> np.ndarray:
    """D^tau of ``a``: joint torque = D^tau @ motor torque (eq. 3.10)."""
    if not isinstance(a, Arm):
        raise InputError("arm", f"is a {type(a).__name__}", "an Arm from controller.model.arm('right' | 'left')")
    return coupling_from_cables(a.cables)


class Decoupler:
    """The four maps of section 1.5.1 with the matrices and inverses computed once.

    motor -> joint position: theta_J = (D^P)^-1 theta_M; joint -> motor position: theta_M = D^P theta_J;
    motor -> joint torque: tau_J = D^tau tau_M;           joint -> motor torque: tau_M = (D^tau)^-1 tau_J.
    """

    def __init__(self, a: Arm):
        self.torque = torque_coupling(a)
        self.torque.flags.writeable = False
        self.torque_inv = np.linalg.inv(self.torque)
        self.torque_inv.flags.writeable = False
        self.position = self.torque.T  # D^P = (D^tau)^T
        self.position_inv = self.torque_inv.T

    def joint_angles(self, angle_motor_rad) -> np.ndarray:
        return self.position_inv @ validate.vector(angle_motor_rad, "angle_motor_rad", N_JOINTS)

    def motor_angles(self, angle_joint_rad) -> np.ndarray:
        return self.position @ validate.vector(angle_joint_rad, "angle_joint_rad", N_JOINTS)

    def joint_torques(self, torque_motor_nm) -> np.ndarray:
        return self.torque @ validate.vector(torque_motor_nm, "torque_motor_nm", N_JOINTS)

    def motor_torques(self, torque_joint_nm) -> np.ndarray:
        return self.torque_inv @ validate.vector(torque_joint_nm, "torque_joint_nm", N_JOINTS)
