"""The admittance treatment modes (chapter 4) on ``controller.admittance``'s step kernels:
``joint-admittance``, ``task-admittance``, ``task-admittance-vg`` (variable gain),
``swivel-admittance`` (chapter 5's swivel support, eq. 5.45) and ``handle-admittance`` (the
single-sensor baseline).

Each mode holds the arm where it is while the device is braked or the enable switch is up, and
starts its target at the current pose at its first tick and at every press, so the cross-fade of
a mode or gain change and every trial start bumpless; the estimator tares the sensors at that
press. The motors carry the device's weight and part of its friction (``controller.modes.SUPPORT``);
the PID tracks the admittance's target with its rate as velocity reference. Gains and bounds: the
largest that keep the mock stable (tested at every bound with stiffer straps,
tests/protocols/test_admittance_modes.py; docs/admittance.md).
"""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np

from controller import jit
from controller.admittance import handle as H
from controller.admittance import joint as J
from controller.admittance import swivel as SW
from controller.admittance import task as T
from controller.errors import InputError
from controller.ik import IkConsts
from controller.modes import (
    SUPPORT,
    ZERO_7,
    DataParam,
    Mode,
    ModeCommand,
    Param,
    get,
    register,
    support,
)
from controller.swivel import limits as swivel_limits
from controller.swivel.predictor import N_PACKED, Predictor

_WEIGHTS = tuple(Param(f"weight_{n}", 1.0, 0.0, 2.0, "", f"weight of the {t} sensor in the sum (eq. 4.6, 4.30)",
                       label=f"{t.capitalize()} sensor weight", display_scale=100.0, display_unit="%")
                 for n, t in (("upper", "upper-arm cuff"), ("forearm", "forearm cuff"), ("handle", "handle"),
                              ("tip", "tip")))
_WEIGHT_NAMES = tuple(w.name for w in _WEIGHTS)


def _weights(p: dict) -> tuple:
    return tuple(p[n] for n in _WEIGHT_NAMES)


class _State:
    """A mode's arrays on one arm: its parameters packed for its kernel, its state, scratch, the
    joint limits, the outputs."""

    def __init__(self, est, params: np.ndarray, n_state: int, n_work: int = 0):
        self.p = params
        self.s = np.zeros(n_state)
        self.work = np.zeros(n_work)
        lim = np.array(est.arm.joint_limits_rad)
        self.lo, self.hi = np.ascontiguousarray(lim[:, 0]), np.ascontiguousarray(lim[:, 1])
        self.q_des, self.qd_des = np.zeros(7), np.zeros(7)
        self.released_s = 0.0  # since the brakes last released (the soft start)
        self.p_soft = params.copy()  # the parameters with the gains ramped during the soft start
        self.extra = np.zeros(7)  # a torque added to the sensors' in joint space (the EMG mode's prediction)


def _idle(est) -> bool:
    """Braked, the switch up, or its press: the target goes back to the current pose."""
    return est.brakes or not est.enable or est.pressed


def _hold(est, cmd: ModeCommand) -> None:
    """Where the arm is, moving as it moves (a start mid-reach)."""
    cmd.hold_at(est.q, est.qd if est.enable and not est.brakes else ZERO_7)


# ------------------------------------------------------------------ task space
# k_i's bounds (m/(N s)) read as eq. 4.6's sum (0.025 faulted 4 of the cohort's 408 trials) and read through
# the arm (at 0.08 p01 faulted on joint 5, with the task modes' joint-5 damping); docs/admittance.md, "Gains and
# stability"
GAIN_MAX_SUM, GAIN_MAX_STATICS = 0.017, 0.07
_GAIN = Param("gain", 0.06, 0.002, GAIN_MAX_STATICS, "m/(N s)", "wrist speed per newton of force error (k_i of "
              "eq. 4.7); at most GAIN_MAX_SUM with the force read as eq. 4.6's sum (``largest_task_gain``)",
              label="Assistance level", display_scale=1000.0, display_unit="mm/s per N")
_TASK = (
    _GAIN,
    Param("compliance", 0.0, 0.0, 0.0001, "m/N", "spring term k_p of eq. 4.7 (with stiff straps k_p K > 1 oscillates)",
          label="Compliance", display_scale=1000.0, display_unit="mm/N"),
    Param("force_rate", 0.0, 0.0, 0.05, "s", "k_d of eq. 4.7 (the force-rate term, -k_d x')", label="Force-rate damping"),
    Param("max_lead", 0.03, 0.005, 0.04, "m", "saturation of the target's lead over the wrist (anti-windup)",
          label="Largest lead", display_scale=100.0, display_unit="cm"),
    Param("decay", 0.5, 0.0, 5.0, "1/s", "rate at which the target falls back to the current pose", label="Decay"),
    Param("gain_orientation", 3.0, 0.2, 5.0, "rad/(N m s)", "wrist rotation speed per N m (eq. 4.13-4.16)",
          label="Wrist assistance"),
    Param("max_lead_orientation", 0.3, 0.05, 0.6, "rad", "saturation of the orientation target's lead",
          label="Largest wrist lead"),
    Param("gain_swivel", 0.5, 0.05, 0.6, "rad/(N m s)", "swivel speed per N m about the shoulder-wrist axis (eq. 4.24)",
          label="Elbow assistance"),
    Param("max_lead_swivel", 0.3, 0.05, 0.6, "rad", "saturation of the swivel target's lead", label="Largest elbow lead"),
) + _WEIGHTS + (
    Param("table_z", -0.45, -0.8, 0.3, "m", "height of a virtual table top (world frame, from the shoulder)",
          label="Virtual table height", display_scale=100.0, display_unit="cm"),
    Param("table_stiffness", 0.0, 0.0, 2000.0, "N/m", "stiffness of the virtual table top (0: none)",
          label="Virtual table stiffness"),
    Param("statics", 1.0, 0.0, 1.0, "", "share of the force error read as the wrist force of the sensors' joint "
          "torques (1), the rest eq. 4.6's sum of forces (0: the dissertation's; docs/admittance.md)",
          label="Force read through the arm", display_scale=100.0, display_unit="%"),
)
def largest_task_gain(statics: float) -> float:
    """The largest k_i the task modes accept at this share of the force read through the arm: from
    GAIN_MAX_SUM (eq. 4.6's sum) to GAIN_MAX_STATICS (read through the arm), in proportion."""
    return GAIN_MAX_SUM + (GAIN_MAX_STATICS - GAIN_MAX_SUM) * statics


def _task_rule(p: dict) -> None:
    """Refuses a gain above ``largest_task_gain`` at the parameters' ``statics``, in the Mode page's
    words and units with the engineering ones beside them."""
    most = largest_task_gain(p["statics"])
    if p["gain"] > most * (1.0 + 1e-9):
        g = _GAIN
        k, unit = g.display_scale, g.display_unit
        raise InputError(f"{g.label} ({g.name})", f"is {p['gain'] * k:g} {unit} with {100.0 * p['statics']:g} % of "
                         f"the force read through the arm", f"{g.lower * k:g} .. {most * k:.4g} {unit} at that share "
                         f"({g.name} <= {most:.4g} {g.unit}; {GAIN_MAX_SUM * k:g} read as eq. 4.6's sum, "
                         f"{GAIN_MAX_STATICS * k:g} read through the arm): lower the assistance first")


_VG = (
    Param("gain_near", 0.006, 0.002, 0.017, "m/(N s)", "the gain at the target (precision); ``gain`` far from it",
          label="Assistance near the target", display_scale=1000.0, display_unit="mm/s per N"),
    Param("near", 0.04, 0.0, 0.3, "m", "distance to the target within which the gain is ``gain_near``",
          label="Near the target", display_scale=100.0, display_unit="cm"),
    Param("far", 0.15, 0.05, 0.5, "m", "distance from which the gain is ``gain``", label="Far from the target",
          display_scale=100.0, display_unit="cm"),
    Param("fast", 0.25, 0.05, 1.0, "m/s", "hand speed at which the full gain applies anywhere", label="Fast hand"),
)


GUIDE_MARGIN_RAD = math.radians(10.0)  # the predicted swivel's interval: this far inside every joint's limits
_SWIVEL = (
    Param("swivel_return", 1.0, 0.2, 5.0, "1/s", "the rate at which the swivel returns to the predicted one "
          "when the elbow stops pushing (eq. 5.45's k_p = elbow assistance / this)", label="Elbow return"),
    Param("max_give_swivel", 1.0, 0.1, 1.5, "rad", "how far the elbow's push may take the swivel from the predicted "
          "one (a patient whose habit differs must be able to keep it)", label="Largest elbow give"),
    Param("swivel_rate", 0.8, 0.1, 2.0, "rad/s", "the fastest the predicted swivel turns the target",
          label="Elbow guidance speed"),
    Param("mouth_medial", 0.17, 0.0, 0.4, "m", "the mouth point of eq. 5.22, toward the body's midline from the "
          "shoulder", label="Mouth, to the midline", display_scale=100.0, display_unit="cm"),
    Param("mouth_forward", 0.09, -0.2, 0.4, "m", "the mouth point, forward of the shoulder", label="Mouth, forward",
          display_scale=100.0, display_unit="cm"),
    Param("mouth_up", 0.16, -0.1, 0.5, "m", "the mouth point, above the shoulder", label="Mouth, up",
          display_scale=100.0, display_unit="cm"),
)


def _mouth_model(mouth_m) -> np.ndarray:
    """The mouth rule with this mouth point as a packed predictor (``controller.swivel.predictor``)."""
    return Predictor("mouth", tuple(float(x) for x in mouth_m), 0.0, (0.0,) * 4, 1.0, ((-1e9,) * 3, (1e9,) * 3),
                     None, 0.0, 0, {}).packed()


def _task_params(p: dict, variable: bool) -> np.ndarray:
    v = np.zeros(T.N_PARAMS)
    v[[T.P_KI, T.P_KP, T.P_KD, T.P_MAXE, T.P_DECAY, T.P_KO, T.P_MAXO, T.P_KS, T.P_MAXS, T.P_TABLE_Z, T.P_TABLE_K]] = (
        p["gain"], p["compliance"], p["force_rate"], p["max_lead"], p["decay"], p["gain_orientation"],
        p["max_lead_orientation"], p["gain_swivel"], p["max_lead_swivel"], p["table_z"], p["table_stiffness"])
    v[T.P_W0:T.P_W0 + 4] = _weights(p)
    v[T.P_STATICS], v[T.P_DAMP2] = p["statics"], T.statics_damping_m2(p["gain"])
    if "swivel_return" in p:  # eq. 5.45: the lead is over the prediction, bounded by the give
        v[T.P_KPS], v[T.P_MAXS] = p["swivel_return"], p["max_give_swivel"]
    if variable:
        v[[T.P_VG, T.P_KNEAR, T.P_VFAST, T.P_DNEAR, T.P_DFAR]] = (
            1.0, min(p["gain_near"], p["gain"]), p["fast"], p["near"], max(p["far"], p["near"] + 0.01))
    return v


def _task_init(variable: bool):
    def init(est, p: dict, data: dict):
        st = _State(est, _task_params(p, variable), T.N_STATE, T.N_WORK)
        st.ik = IkConsts(est.arm)
        st.target = np.array(data["target_m"] if data.get("target_m") is not None else np.full(3, math.nan))
        # near a straight elbow: the joint-space law at its defaults, with these sensor weights
        st.joint = _joint_init(est, dict(get("joint-admittance").defaults(), **{n: p[n] for n in _WEIGHT_NAMES}), {})
        st.q_out, st.qd_out = np.zeros(7), np.zeros(7)
        st.guided = "swivel_return" in p  # eq. 5.45's predicted swivel
        if st.guided:  # the mouth in the arm's world frame (x to the patient's right on either side)
            medial = -1.0 if est.arm.side == "right" else 1.0
            mouth = np.asarray(est.arm.shoulder_m, float) + (medial * p["mouth_medial"], p["mouth_forward"],
                                                             p["mouth_up"])
            fitted = data.get("swivel_model")
            st.model = np.array(fitted, dtype=float) if fitted is not None else _mouth_model(mouth)
            lim = np.array(est.arm.joint_limits_rad) + np.array([GUIDE_MARGIN_RAD, -GUIDE_MARGIN_RAD])
            st.guide_arm = replace(est.arm, joint_limits_rad=lim)  # never guided closer than this to a stop
        _task_reset(st, est)
        return st
    return init


def _task_reset(st: _State, est) -> None:
    T.reset_kernel(st.s, est.frames.links, est.frames.frames[est.tool_index], est.swivel_rad, est.q)
    J.reset_kernel(st.joint.s, est.q)
    st.share = st.goal = 1.0 if est.q[3] >= T.JOINT_BELOW_RAD else 0.0  # the task-space law's share of the target
    st.phi_eq = est.swivel_rad if math.isfinite(est.swivel_rad) else 0.0  # eq. 5.45's, from the arm's own
    st.interval, st.ticks = (math.nan, math.nan), 0


def _handover(st: _State, est) -> None:
    """The task law's share moves toward 1 above TASK_ABOVE_RAD of elbow flexion and toward 0
    below JOINT_BELOW_RAD, over HANDOVER_S; the law with no share is kept at the current pose, and
    the joint law's gains ramp up from the start of its fade in (the soft start: the cuffs may be
    pushing hard on a fast return, which its full gains answered with its largest lead at once)."""
    elbow = est.q[3]
    if elbow > T.TASK_ABOVE_RAD or elbow < T.JOINT_BELOW_RAD:  # between them: the last goal (hysteresis)
        st.goal = 1.0 if elbow > T.TASK_ABOVE_RAD else 0.0
    step = est.dt_s / T.HANDOVER_S
    st.share = min(st.share + step, 1.0) if st.goal > st.share else max(st.share - step, 0.0)
    if st.share == 0.0:
        T.reset_kernel(st.s, est.frames.links, est.frames.frames[est.tool_index], est.swivel_rad, est.q)
    elif st.share == 1.0:  # the joint law waits at the current pose; its gains ramp up from the fade's start
        J.reset_kernel(st.joint.s, est.q)
        st.joint.released_s = 0.0


def _guide(st: _State, est, p: dict) -> float:
    """Eq. 5.45's phi_eq this tick: the mouth rule's swivel, in the valid interval (section 5.4.1)
    that holds the arm's swivel, approached at ``swivel_rate`` (``controller.admittance.swivel``)."""
    if st.ticks % SW.INTERVAL_EVERY == 0 and math.isfinite(est.swivel_rad):
        tool = np.ascontiguousarray(est.frames.frames[est.tool_index])
        intervals = swivel_limits.intervals_of(st.guide_arm, tool)
        if intervals:  # the one that holds the arm's swivel, else the nearest
            now = est.swivel_rad
            st.interval = min(intervals, key=lambda iv: abs(math.remainder(swivel_limits.clamp(now, [iv], now) - now,
                                                                            2.0 * math.pi)))
    st.ticks += 1
    if st.share == 0.0 and math.isfinite(est.swivel_rad):  # the joint-space law drives: start from the arm's
        st.phi_eq = est.swivel_rad
    st.phi_eq = SW.guide_kernel(est.frames.links, est.frames.axes, st.model, st.interval[0], st.interval[1],
                                p["swivel_rate"] * est.dt_s, st.phi_eq)
    return st.phi_eq


SOFT_START_S = 0.5  # after the brakes release (a press, a reset after a fault) the gains ramp up over this


def _soft_start(st: _State, est, gains: tuple) -> np.ndarray:
    """The packed parameters with the ``gains`` (indices) scaled from 0 to 1 over SOFT_START_S since
    the brakes released: a patient still pulling on a device that stopped mid-reach (an E-STOP, a
    fault) is not let go at once (joint 7 reached 5 rad/s within 0.14 s of a reset; tests/faults)."""
    st.released_s += est.dt_s
    ramp = st.released_s / SOFT_START_S
    if ramp >= 1.0:
        return st.p
    st.p_soft[:] = st.p
    for g in gains:  # (two or three numbers, no temporary array in the tick)
        st.p_soft[g] = st.p[g] * ramp
    return st.p_soft


_TASK_GAINS = (T.P_KI, T.P_KO, T.P_KS)
# Joint 5's PID (kd 0.5 N m s/rad against kp 20 N m/rad) is damped 0.42-0.51 of critical on the device's
# inertia; the task law's swivel rang it at 6-7.5 Hz until it passed 4 rad/s. The task modes add this
# damping on joint 5 against their target's rate (kd 1.5 in all, 1.26-1.52 of critical): docs/admittance.md,
# "Joint 5's damping". Only here: the handle baseline's free elbow is held by the PID's damping alone, and a
# PID kd of 1.5 saturated subject 4's upper-arm sensor in 3 of its 6 handle trials.
JOINT5_DAMPING_NMS = 1.0
_DAMPING = JOINT5_DAMPING_NMS * np.eye(7)[4]  # per joint, for ``T.blend_kernel``
_JOINT_GAINS = (J.P_KI_ARM, J.P_KI_WRIST)


def _task_step(st: _State, est, p: dict, data: dict, cmd: ModeCommand):
    if _idle(est):
        _task_reset(st, est)
        st.released_s = st.joint.released_s = 0.0
        _hold(est, cmd)
    else:
        fs, ik, jt = est.frames, st.ik, st.joint
        _handover(st, est)
        phi_eq = _guide(st, est, p) if st.guided else math.nan
        T.step_kernel(_soft_start(st, est, _TASK_GAINS), est.dt_s, est.wrench_world, fs.jac, fs.frames, est.sensor_index, est.tool_index, fs.links, fs.axes,
                      est.q, est.qd, est.swivel_rad, st.target, phi_eq, ik.w, ik.pts, ik.tool0_inv, ik.branch,
                      ik.lengths, ik.wrist_in_tool, st.lo, st.hi, st.s, st.work, st.q_des, st.qd_des)
        J.step_kernel(_soft_start(jt, est, _JOINT_GAINS), est.dt_s, est.wrench_world, fs.jac, est.sensor_index,
                      jt.extra, est.q, est.qd, st.lo, st.hi, jt.s,
                      jt.q_des, jt.qd_des)
        T.blend_kernel(st.share, st.q_des, st.qd_des, jt.q_des, jt.qd_des, st.q_out, st.qd_out, _DAMPING, est.qd,
                       cmd.tau_ff)
        cmd.hold_at(st.q_out, st.qd_out)
    support(cmd, p)
    return st


# ------------------------------------------------------------------ joint space
_JOINT = (
    Param("gain", 0.6, 0.05, 1.5, "rad/(N m s)", "shoulder and elbow speed per N m of joint torque (k_i of eq. 4.31)",
          label="Assistance level"),
    Param("gain_wrist", 3.0, 0.5, 8.0, "rad/(N m s)", "wrist joints' speed per N m", label="Wrist assistance"),
    Param("compliance", 0.0, 0.0, 0.002, "rad/(N m)", "spring term k_p of eq. 4.31", label="Compliance"),
    Param("force_rate", 0.0, 0.0, 0.05, "s", "k_d of eq. 4.31 (-k_d qd)", label="Force-rate damping"),
    Param("max_lead", 0.15, 0.02, 0.3, "rad", "saturation of each joint target's lead (anti-windup)",
          label="Largest lead"),
    Param("decay", 0.5, 0.0, 5.0, "1/s", "rate at which the target falls back to the current pose", label="Decay"),
) + _WEIGHTS


def _joint_init(est, p: dict, data: dict):
    v = np.zeros(J.N_PARAMS)
    v[[J.P_KI_ARM, J.P_KI_WRIST, J.P_KP, J.P_KD, J.P_MAXE, J.P_DECAY]] = (
        p["gain"], p["gain_wrist"], p["compliance"], p["force_rate"], p["max_lead"], p["decay"])
    v[J.P_W0:J.P_W0 + 4] = _weights(p)
    st = _State(est, v, J.N_STATE)
    J.reset_kernel(st.s, est.q)
    return st


def _joint_step(st: _State, est, p: dict, data: dict, cmd: ModeCommand):
    if _idle(est):
        J.reset_kernel(st.s, est.q)
        st.released_s = 0.0
        _hold(est, cmd)
    else:
        J.step_kernel(_soft_start(st, est, _JOINT_GAINS), est.dt_s, est.wrench_world, est.frames.jac, est.sensor_index,
                      st.extra, est.q, est.qd, st.lo, st.hi,
                      st.s, st.q_des, st.qd_des)
        cmd.hold_at(st.q_des, st.qd_des)
    support(cmd, p)
    return st


# ------------------------------------------------------------------ the baseline at the handle
_HANDLE = (
    Param("mass", 3.0, 0.5, 20.0, "kg", "virtual mass of the handle", label="Virtual mass"),
    Param("damping", 50.0, 20.0, 500.0, "N s/m", "virtual damping (1 / damping: speed per newton)",
          label="Virtual damping"),
    Param("stiffness", 0.0, 0.0, 500.0, "N/m", "virtual spring to where the trial started (0: free motion)",
          label="Virtual stiffness"),
    Param("inertia", 0.02, 0.005, 0.5, "kg m^2", "virtual rotational inertia", label="Virtual inertia"),
    Param("damping_rotation", 0.5, 0.1, 5.0, "N m s/rad", "virtual rotational damping", label="Wrist damping"),
    Param("stiffness_rotation", 0.0, 0.0, 20.0, "N m/rad", "virtual rotational spring", label="Wrist stiffness"),
    Param("max_lead", 0.03, 0.005, 0.08, "m", "saturation of the target's lead over the handle", label="Largest lead",
          display_scale=100.0, display_unit="cm"),
)


def _handle_init(est, p: dict, data: dict):
    v = np.zeros(H.N_PARAMS)
    v[[H.P_M, H.P_D, H.P_K, H.P_I, H.P_DR, H.P_KR, H.P_MAXE]] = (
        p["mass"], p["damping"], p["stiffness"], p["inertia"], p["damping_rotation"], p["stiffness_rotation"],
        p["max_lead"])
    st = _State(est, v, H.N_STATE, H.N_WORK)
    st.handle = est.frames.c.index["handle_sensor"]
    H.reset_kernel(st.s, est.frames.frames[st.handle])
    return st


def _handle_step(st: _State, est, p: dict, data: dict, cmd: ModeCommand):
    fs = est.frames
    if _idle(est):
        H.reset_kernel(st.s, fs.frames[st.handle])
        _hold(est, cmd)
    else:
        H.step_kernel(st.p, est.dt_s, est.wrench_world, fs.frames, fs.jac, st.handle, est.q, st.lo, st.hi, st.s,
                      st.work, st.q_des, st.qd_des)
        cmd.hold_at(st.q_des, st.qd_des)
    support(cmd, p)
    return st


_SWIVEL_MODEL = DataParam("swivel_model", (N_PACKED,), -1e9, 1e9, "", "the patient's fitted swivel predictor "
                          "(Predictor.packed()); without it the mouth rule at the mouth point of the parameters",
                          source="mouth.packed", required=False)
_TARGET = DataParam("target_m", (3,), -2.0, 2.0, "m", "the active target's position (world frame), for the gain "
                    "schedule", required=False)

register(Mode("joint-admittance", "Joint-space admittance (4 sensors)",
              "The device moves the way the patient pushes: each sensor's wrench becomes joint torques through its "
              "Jacobian (eq. 4.25-4.31).", _JOINT + SUPPORT, _joint_init, _joint_step))
register(Mode("task-admittance", "Task-space admittance (4 sensors)",
              "The device moves the way the patient pushes: the hand's position and orientation and the elbow's "
              "swivel follow the four sensors (eq. 4.1-4.24), through the inverse kinematics.",
              _TASK + SUPPORT, _task_init(False), _task_step, rule=_task_rule))
register(Mode("task-admittance-vg", "Task-space admittance, variable gain",
              "Task-space admittance whose assistance is high in free space and low near the target, for fast "
              "reaches and precise insertion (beyond the dissertation: its section 4.4).",
              _TASK + _VG + SUPPORT, _task_init(True), _task_step, data=(_TARGET,), rule=_task_rule))
register(Mode("swivel-admittance", "Task-space admittance with swivel support",
              "Task-space admittance whose elbow follows the predicted swivel (the arm ready to bring the hand to "
              "the mouth, eq. 5.22-5.24) within the joint limits, the patient's elbow still able to move it "
              "(eq. 5.45, chapter 5).", _TASK + _SWIVEL + SUPPORT, _task_init(False), _task_step, data=(_SWIVEL_MODEL,),
              rule=_task_rule))
register(Mode("handle-admittance", "Handle admittance (1 sensor, baseline)",
              "A mass-damper at the handle only, as a single-sensor admittance controller does; the elbow is left "
              "free. For comparison with the four-sensor modes.", _HANDLE + SUPPORT, _handle_init, _handle_step))


def warm_estimate():
    """An estimate of a moving, enabled right arm: what the modes' warm-ups step once."""
    from controller.decoupling import Decoupler
    from controller.estimate import Estimate
    from controller.gravity import table_parameters
    from controller.model import arm

    a = arm("right")
    est = Estimate(a, table_parameters(a), Decoupler(a).position_inv)
    est.update(SimpleNamespace(t_s=0.0, angle_motor_rad=np.radians([10.0, 20.0, 0.0, 40.0, 0.0, 0.0, 0.0]),
                               velocity_motor_radps=np.zeros(7), enable=True, brakes_engaged=False,
                               wrenches_in_sensor=np.ones((4, 6)), emg_v=np.zeros((2, 7))), 0.001)
    est.pressed = False
    return est


# joint-space admittance's pieces, for a mode built on it (the EMG mode, controller/emg/mode.py,
# registered from here: it needs these, and any import order must give the whole registry)
JOINT_PARAMS, joint_init, joint_step = _JOINT, _joint_init, _joint_step
from controller.emg import mode as _emg  # noqa: E402,F401


@jit.warms
def _warm() -> None:
    """Compile (or load) the admittance kernels before any loop ticks: each mode's first tick and
    one of its law."""
    est = warm_estimate()
    for name in ("joint-admittance", "task-admittance", "task-admittance-vg", "swivel-admittance", "handle-admittance"):
        mode = get(name)
        p = mode.check_params({})
        mode.step(mode.init(est, p, {}), est, p, {}, ModeCommand())
