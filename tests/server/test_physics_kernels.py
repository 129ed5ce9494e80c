"""The mock's compiled chain dynamics against Pinocchio: the articulated-body forward dynamics
(``aba_chain``) and the inverse dynamics (``rnea_chain``) of the device's and a patient's chain,
on random states, in the world coordinates the kernels use."""

import numpy as np
import pinocchio as pin
import pytest

from controller import model
from controller.frames import ArmConsts, links_kernel
from controller.gravity import pinocchio_model
from server.sim.config import load
from server.sim.dynamics import SCRATCH, aba_chain, dynamics_table, rnea_chain
from server.sim.patient import VirtualPatient

TOL = 1e-9  # relative to the size of the quantities compared


def _chains():
    dev = model.arm("right")
    dm = pinocchio_model(dev)
    dm.armature = np.linspace(0.01, 0.07, 7)  # armature enters D_i: the kernel must add it as Pinocchio does
    vp = VirtualPatient(load("p01_mild"), dev, np.random.default_rng(0))
    return [("device", dev, dm), ("patient", vp.arm, vp.model)]


@pytest.mark.parametrize("name, arm, m", _chains(), ids=lambda v: v if isinstance(v, str) else "")
def test_aba_and_rnea_match_pinocchio_on_random_states(name, arm, m):
    m.gravity.linear = np.array([0.0, 0.0, -model.GRAVITY_MPS2])
    data = m.createData()
    c = ArmConsts(arm)
    dyn = np.ascontiguousarray(dynamics_table(m, np.array(m.armature)))
    links, axes_world = np.zeros((7, 4, 4)), np.zeros((7, 3))
    scratch, out = np.zeros((7, SCRATCH)), np.zeros(7)
    gravity = np.array([0.0, 0.0, -model.GRAVITY_MPS2])
    rng = np.random.default_rng(7)
    worst_aba = worst_rnea = 0.0
    for _ in range(200):
        q = model.random_configurations(arm, 1, rng)[0]
        qd, tau, qdd = rng.normal(size=7) * 2.0, rng.normal(size=7) * 5.0, rng.normal(size=7) * 10.0
        links_kernel(c.axes, c.points, q, links, axes_world)
        aba_chain(links, axes_world, dyn, qd, tau, gravity, out, scratch)
        want = pin.aba(m, data, q, qd, tau)
        worst_aba = max(worst_aba, np.max(np.abs(out - want)) / (1.0 + np.max(np.abs(want))))
        rnea_chain(links, axes_world, dyn, qd, qdd, gravity, out, scratch)
        want = pin.rnea(m, data, q, qd, qdd)
        worst_rnea = max(worst_rnea, np.max(np.abs(out - want)) / (1.0 + np.max(np.abs(want))))
    print(f"{name}: ABA {worst_aba:.1e}, RNEA {worst_rnea:.1e}")
    assert worst_aba < TOL and worst_rnea < TOL
