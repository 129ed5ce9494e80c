"""The ``emg-admittance`` mode (figure 6.1): the EMG's prediction of the patient's joint torque as
feed-forward, joint-space admittance closing the loop.

The muscle model is the patient's accepted fit (``controller.emg.fitting``, packed by ``pack``):
each tick the estimator's EMG envelopes (section 6.1.1, ``est.emg.last``) become activations
(MVC normalisation, the nonlinear gain), the paths give lengths and moment arms at the posture,
the Hill model forces (eq. 6.10), and eq. 6.11 the muscles' torque on joints 1-4. What the
muscles do beyond holding up the patient's own arm (the fit's limb moments and offsets) is the
patient's intent; eq. 6.12's admittance (theta = k_p tau + k_i int tau + k_d theta', the joint
admittance of eq. 4.31) moves the device by the sensors' torque plus ``emg_gain`` times that
intent, on the joints the fit scores (1, 2 and 4: ``fitting.JOINT_WEIGHTS``). If the prediction
is wrong, the patient's push on the sensors corrects it: admittance closes the loop. Each joint
gets the prediction in proportion to the fit's held-out evidence that it predicts the patient's
push there (``trust``: beyond the dissertation, which applied it everywhere).

Rate: the muscle model runs at ``1 / STAGES`` of the loop rate (91 Hz at 1 kHz): the moment arms
are central differences over 11 postures (``paths.STEP_RAD``), one posture's lengths per tick (10 us,
so no tick carries the whole update), then the Hill step and the torques at the eleventh. The
activations' envelope moves below 5 Hz, so 91 Hz loses nothing.
"""

from __future__ import annotations

import math

import numpy as np

from controller import jit
from controller.admittance.modes import JOINT_PARAMS, joint_init, joint_step
from controller.emg import hill, paths
from controller.modes import SUPPORT, DataParam, Mode, ModeCommand, Param, register

N_MUSCLES = len(paths.MUSCLES)
STAGES = 1 + 2 * paths.N_JOINTS  # the stencil's postures, one per tick
MODE_BISECTIONS = 20  # L_CE to (bracket) / 2^20: below 0.01 um
# the packed model: Hill parameters (7 x 10), MVC (7), the gain's A, limb moments (2), joint
# offsets (4), and the trust per joint 1-4 (``trust``)
P_HILL, P_MVC, P_SHAPE, P_LIMB, P_OFFSET, P_TRUST = 0, 70, 77, 78, 80, 84
N_PACKED = 88
INTENT_JOINTS = (0, 1, 3)


def trust(r2_interaction_held_out) -> np.ndarray:
    """How much of the prediction each joint gets: its held-out R^2 against the sensors' torque
    (``FitResult.r2_interaction_held_out``), clipped to [0, 1]. Where the muscles' prediction of
    the patient's push is no better than a constant (R^2 <= 0) it would only be a disturbance for
    the admittance loop to correct, so that joint runs as joint admittance."""
    r2 = np.nan_to_num(np.asarray(r2_interaction_held_out, dtype=float), nan=0.0)
    return np.clip(r2, 0.0, 1.0)


def pack(params: np.ndarray, mvc_v, shape_a: float, limb_moments_kg_m, offsets_nm, trust_=(1.0,) * 4) -> np.ndarray:
    """The fit as the mode's data vector (``N_PACKED``); ``trust_`` per joint 1-4 (``trust``)."""
    out = np.zeros(N_PACKED)
    out[P_HILL:P_MVC] = np.asarray(params, dtype=float).reshape(-1)
    out[P_MVC:P_SHAPE] = mvc_v
    out[P_SHAPE] = shape_a
    out[P_LIMB:P_OFFSET] = limb_moments_kg_m
    out[P_OFFSET:P_TRUST] = offsets_nm
    out[P_TRUST:] = trust_
    return out


_MODEL = DataParam("emg_model", (N_PACKED,), -1e6, 1e6, "", "the patient's accepted EMG fit (fitting, packed)",
                   source="emg.packed")
_EMG = (Param("emg_gain", 1.0, 0.0, 1.5, "", "fraction of the predicted muscle torque added to the sensors' "
              "(0: joint admittance)", label="EMG assistance", display_scale=100.0, display_unit="%"),)


class _EmgState:
    def __init__(self, est, p: dict, data: dict):
        self.joint = joint_init(est, p, data)
        m = np.array(data["emg_model"], dtype=float)
        self.hill = np.ascontiguousarray(m[P_HILL:P_MVC].reshape(N_MUSCLES, 10))
        self.inv_mvc = 1.0 / m[P_MVC:P_SHAPE]
        self.shape_a = float(m[P_SHAPE])
        self.linear = np.ascontiguousarray(m[P_LIMB:P_TRUST])  # limb moments (2), offsets (4)
        self.trust = np.clip(m[P_TRUST:], 0.0, 1.0)
        self.consts = paths.posture_constants()
        self.stencil = np.zeros((STAGES, N_MUSCLES))
        self.q0 = np.zeros(7)
        self.qs = np.zeros(7)
        self.l_ce = np.zeros(N_MUSCLES)
        self.act = np.zeros(N_MUSCLES)
        self.intent = np.zeros(7)  # the predicted intent (N m), joints 1-4
        self.stage = 0
        self.fresh = True  # the CE lengths start from the isometric solution


def _init(est, p: dict, data: dict):
    return _EmgState(est, p, data)


def _step(st: _EmgState, est, p: dict, data: dict, cmd: ModeCommand):
    if est.brakes or not est.enable or est.pressed:
        st.stage, st.fresh = 0, True
        st.intent[:] = 0.0
    else:
        if st.stage == 0:
            st.q0[:] = est.q
        stencil_posture(st.q0, st.stage, st.qs)
        paths.group_lengths_kernel(st.qs, *st.consts, st.stencil[st.stage])
        st.stage += 1
        if st.stage == STAGES:
            update_kernel(st.stencil, st.hill, est.emg.last, st.inv_mvc, st.shape_a, st.l_ce, st.fresh,
                          STAGES * est.dt_s, est.frames.links, est.frames.axes, st.linear, st.act, st.intent)
            st.stage, st.fresh = 0, False
    g = p["emg_gain"]
    for j in INTENT_JOINTS:
        st.joint.extra[j] = g * st.trust[j] * st.intent[j]
    joint_step(st.joint, est, p, data, cmd)
    return st


@jit.kernel
def stencil_posture(q0, stage, out) -> None:
    """The stage's posture: q0, then q0 +- STEP_RAD on each of joints 1-5 in turn."""
    for j in range(7):
        out[j] = q0[j]
    if stage > 0:
        j = (stage - 1) // 2
        out[j] += paths.STEP_RAD if (stage - 1) % 2 == 0 else -paths.STEP_RAD


@jit.kernel
def update_kernel(stencil, params, envelope, inv_mvc, shape_a, l_ce, fresh, dt, links, axes, linear, act,
                  intent) -> None:
    """Activations from the envelopes, moment arms from the stencil, one Hill step per muscle
    (from the isometric solution when ``fresh``), eq. 6.11 on joints 1-4, less the torque that
    holds the limb up and the offsets: the intent (N m) into ``intent[:4]``."""
    n = stencil.shape[1]
    for m in range(n):
        u = min(max(envelope[m] * inv_mvc[m], 0.0), 1.0)
        act[m] = u if abs(shape_a - 1.0) < 1e-9 else (shape_a ** u - 1.0) / (shape_a - 1.0)
    for j in range(4):
        intent[j] = 0.0
    for m in range(n):
        v = params[m]
        length = stencil[0, m]
        if fresh:
            l_ce[m] = hill.ce_step(length, act[m], 0.0, math.inf, v, MODE_BISECTIONS)
        l_ce[m] = hill.ce_step(length, act[m], l_ce[m], dt, v, MODE_BISECTIONS)
        force = v[3] * math.expm1(v[4] * max(length - l_ce[m] - v[5], 0.0)) \
            + v[6] * math.expm1(v[7] * max(length - v[8], 0.0))
        for j in range(4):
            arm = -(stencil[1 + 2 * j, m] - stencil[2 + 2 * j, m]) / (2.0 * paths.STEP_RAD)
            intent[j] += force * arm
    # the limb's weight (``fitting.limb_gravity_regressor``) and the offsets
    e0, e1, e2 = links[3, 0, 3], links[3, 1, 3], links[3, 2, 3]
    w0, w1, w2 = links[4, 0, 3] - e0, links[4, 1, 3] - e1, links[4, 2, 3] - e2
    ne, nw = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2), math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    g = 9.81
    for j in range(4):
        # -axis . (d x g) with g = (0, 0, -9.81): d x g = (-9.81 d_y, 9.81 d_x, 0)
        up = -(axes[j, 0] * (-g * e1 / ne) + axes[j, 1] * (g * e0 / ne)) if j < 3 else 0.0
        fore = -(axes[j, 0] * (-g * w1 / nw) + axes[j, 1] * (g * w0 / nw))
        intent[j] -= up * linear[0] + fore * linear[1] + linear[2 + j]


register(Mode("emg-admittance", "EMG + joint admittance",
              "The device moves the way the patient's muscles say they will push: the EMG's prediction of the joint "
              "torque (the patient's accepted fit, chapter 6) added to the sensors' in joint-space admittance, which "
              "closes the loop.", _EMG + JOINT_PARAMS + SUPPORT, _init, _step, data=(_MODEL,)))


def default_model() -> np.ndarray:
    """A plausible packed model when a patient has none (benchmarks, the fault matrix, warm-up):
    DAS4's own muscle parameters, MVC 0.5 V, Winter's limb of a 75 kg adult, no offsets."""
    from controller.emg.fitting import full_params, parameter_box

    return pack(full_params(parameter_box()[0]), np.full(N_MUSCLES, 0.5), 1.0, (0.75, 0.28), np.zeros(4))


@jit.warms
def _warm() -> None:
    """Compile (or load) the mode's kernels: one full muscle update."""
    from controller.admittance.modes import warm_estimate
    from controller.modes import get

    est = warm_estimate()
    mode = get("emg-admittance")
    p = mode.check_params({})
    data = mode.check_data({"emg_model": default_model()})
    st = mode.init(est, p, data)
    for _ in range(STAGES):
        st = mode.step(st, est, p, data, ModeCommand())
