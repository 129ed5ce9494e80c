"""The straps' stiffness in each cuff's own frame (server/sim/physics_kernels.py): a cuff is softer along
the limb than across it (docs/mock-device.md). The compiled world against the numpy oracle
(tests/oracles/numpy_physics.py, which writes the stiffness as R diag(k) R^T in the world frame
instead of rotating the coordinates), and the softer axis checked by what it means: along the
segment the device's own kinematics give, not the sensor frame's z."""

import numpy as np
import pytest

from controller import kinematics as K, model
from server.sim import physics as P
from server.sim.config import load
from server.sim.patient import VirtualPatient
from tests.oracles import numpy_physics as O

ACROSS, ALONG, ROT, ROT_ALONG = 3400.0, 1200.0, 11.0, 2.0  # N/m, N/m, N m/rad, N m/rad


def _worlds(along: float, rot_along: float):
    arm = model.arm("right")
    vp = VirtualPatient(load("p01_mild"), arm, np.random.default_rng(0))
    cuff = (ACROSS, 30.0, ROT, 0.05, along, rot_along)
    strap = {"upper_sensor": cuff, "forearm_sensor": cuff, "handle": (5000.0, 30.0, 8.0, 0.05, 5000.0, 8.0)}
    body = vp.body(strap)
    oracle_body = O.PatientBody(model=vp.model, limits_rad=body.limits_rad, damping_nms=body.damping_nms,
                                limit_stiffness_nm_per_rad=body.limit_stiffness_nm_per_rad, strap=strap)
    return arm, vp, P.World(arm, P.DeviceParams(), body), O.World(arm, O.DeviceParams(), oracle_body)


def _random_state(arm, vp, rng):
    """The device somewhere in its range, the patient's arm near it (a few degrees off), moving."""
    qd = model.random_configurations(arm, 1, rng)[0]
    qh = np.clip(qd + rng.normal(size=7) * 0.05, vp.arm.joint_limits_rad[:, 0], vp.arm.joint_limits_rad[:, 1])
    return np.concatenate([qd, qh]), rng.normal(size=14) * 0.5


def test_the_compiled_straps_agree_with_the_oracle_with_a_softer_axis():
    arm, vp, world, oracle = _worlds(ALONG, ROT_ALONG)
    world.brakes = oracle.brakes = False
    rng = np.random.default_rng(3)
    for _ in range(50):
        q, v = _random_state(arm, vp, rng)
        tau = rng.normal(size=14) * 3.0
        world.q[:], world.v[:] = q, v
        oracle.q, oracle.v = q.copy(), v.copy()
        out = world.outputs(tau)
        ref = O.Outputs()
        acc_ref = oracle._accelerations(oracle._kinematics(q), q, v, tau, ref)
        acc = world.accelerations(tau)
        assert np.allclose(acc, acc_ref, rtol=1e-8, atol=1e-8 * np.abs(acc_ref).max())
        wrench_ref = np.array([ref.strap_wrench[s] for s in O.STRAPS])
        assert np.allclose(out.strap_wrench, wrench_ref, rtol=1e-9, atol=1e-9 * np.abs(wrench_ref).max())


@pytest.mark.parametrize("strap, segment", [(0, ("shoulder", "elbow")), (1, ("elbow", "wrist"))],
                         ids=["upper", "forearm"])
def test_a_cuff_is_softer_along_its_segment_and_as_stiff_across(strap, segment):
    """The same posture with the isotropic cuff and with one a third as stiff along the limb:
    the force along the device's segment (shoulder to elbow, elbow to wrist, from its forward
    kinematics) scales by 1200 / 3400, the force across it is unchanged."""
    arm, vp, soft, _ = _worlds(ALONG, ROT)
    _, _, iso, _ = _worlds(ACROSS, ROT)
    rng = np.random.default_rng(11)
    for _ in range(20):
        q, _ = _random_state(arm, vp, rng)
        forces = []
        for world in (iso, soft):
            world.q[:], world.v[:] = q, 0.0
            forces.append(world.outputs(np.zeros(14)).strap_wrench[strap, :3].copy())
        fk = K.forward(arm, q[:7])
        a, b = (np.asarray(getattr(fk, p) if p != "shoulder" else arm.shoulder_m) for p in segment)
        axis = (b - a) / np.linalg.norm(b - a)
        along_iso, along_soft = forces[0] @ axis, forces[1] @ axis
        assert abs(along_iso) > 1e-3  # the patient's arm is off the device's: something to scale (N)
        assert along_soft == pytest.approx(along_iso * ALONG / ACROSS, rel=1e-6)
        assert np.allclose(forces[1] - along_soft * axis, forces[0] - along_iso * axis, atol=1e-9)
