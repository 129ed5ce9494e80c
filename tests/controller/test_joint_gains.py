"""Joint 5's damping on the device's own inertia: zeta = kd / (2 sqrt(kp M_55)), M the mass matrix from
Pinocchio's CRBA (the mock's device, the rotors as armature), over random configurations. The PID
alone (kd 0.5) leaves joint 5 the least damped of joints 3-7, and the task law's swivel rang it at
6-7.5 Hz until it passed 4 rad/s; the task modes add ``JOINT5_DAMPING_NMS`` against their target's
rate (docs/admittance.md, "Joint 5's damping")."""

import numpy as np
import pinocchio as pin
import pytest

from controller.admittance.modes import JOINT5_DAMPING_NMS
from controller.joint_control import PidGains
from controller.model import arm, random_configurations
from server.sim.physics import DeviceParams, World


def _damping_ratios(side, kd, n=200):
    a = arm(side)
    world = World(a, DeviceParams())
    kp = np.array(PidGains().kp_nm_per_rad)
    out = []
    for q in random_configurations(a, n, np.random.default_rng(1)):
        mass = pin.crba(world.model, world.data, np.asarray(q, dtype=float))
        out.append(np.asarray(kd) / (2.0 * np.sqrt(kp * np.diag(mass))))
    return np.array(out)


@pytest.mark.parametrize("side", ("right", "left"))
def test_the_task_modes_damp_joint_5_to_about_critical(side):
    pid = np.array(PidGains().kd_nms_per_rad)
    alone = _damping_ratios(side, pid)
    others = alone[:, [2, 3, 5, 6]]  # joints 3, 4, 6, 7
    assert alone[:, 4].max() < others.min(), np.round(alone.min(axis=0), 2)  # the PID alone: joint 5 the least
    task = _damping_ratios(side, pid + JOINT5_DAMPING_NMS * np.eye(7)[4])[:, 4]
    assert 1.2 <= task.min() and task.max() <= 1.6, (task.min(), task.max())  # no overshoot, not sluggish
