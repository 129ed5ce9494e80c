"""The admittance treatment modes (chapter 4) on ``controller.admittance``'s step kernels:
``joint-admittance``, ``task-admittance``, ``task-admittance-vg`` (variable gain) and
``handle-admittance`` (the single-sensor baseline).

Each mode holds the arm where it is while the device is braked or the enable switch is up, and
starts its integrators afresh at the current pose at every press (so the cross-fade of a mode or
gain change and every new trial start bumpless); the estimator tares the sensors at that press.
The motors carry the device's weight (``gravity_support``) and part of its friction; the PID
tracks the admittance's target with its rate as velocity reference. Gains and bounds: tested on
the mock at every bound with the stiffest strap (tests/controller/test_admittance_modes.py).
"""

from __future__ import annotations

import math

import numpy as np

from controller import admittance as A
from controller.ik import IkConsts
from controller.modes import DataParam, Mode, ModeCommand, Param, register

_WEIGHT = dict(label="Weight support", display_scale=100.0, display_unit="%")
_FRICTION = dict(label="Friction help", display_scale=100.0, display_unit="%")
_SUPPORT = (Param("gravity_support", 1.0, 0.5, 1.0, "", "fraction of the device's weight the motors carry", **_WEIGHT),
            Param("friction_comp", 0.5, 0.0, 1.0, "", "fraction of the modelled joint friction compensated", **_FRICTION))
_WEIGHTS = tuple(Param(f"weight_{n}", 1.0, 0.0, 2.0, "", f"weight of the {t} sensor in the sum (eq. 4.6, 4.30)",
                       label=f"{t.capitalize()} sensor weight", display_scale=100.0, display_unit="%")
                 for n, t in (("upper", "upper-arm cuff"), ("forearm", "forearm cuff"), ("handle", "handle"),
                              ("tip", "tip")))


def _limits(est):
    lim = np.array(est.arm.joint_limits_rad)
    return np.ascontiguousarray(lim[:, 0]), np.ascontiguousarray(lim[:, 1])


class _State:
    """A mode's arrays: parameters packed for its kernel, its state, constants, outputs."""

    def __init__(self, est, params: np.ndarray, n_state: int):
        self.p = params
        self.s = np.zeros(n_state)
        self.lo, self.hi = _limits(est)
        self.ik = IkConsts(est.arm)
        self.q_des, self.qd_des = np.zeros(7), np.zeros(7)
        self.target = np.full(3, math.nan)
        self.refused = 0
        self.fresh = True  # the first tick starts at the current pose (a switch mid-reach is bumpless)


def _idle(st: _State, est) -> bool:
    """Braked, the switch up, or its press: the target resets to the current pose (and at the first tick)."""
    fresh, st.fresh = st.fresh, False
    return fresh or est.brakes or not est.enable or est.pressed


# ------------------------------------------------------------------ task space
_TASK = (
    Param("gain", 0.015, 0.002, 0.017, "m/(N s)", "wrist speed per newton of force error (k_i of eq. 4.7)",
          label="Assistance level", display_scale=1000.0, display_unit="mm/s per N"),
    Param("compliance", 0.0, 0.0, 0.0001, "m/N", "spring term k_p of eq. 4.7 (with stiff straps k_p K > 1 oscillates)",
          label="Compliance", display_scale=1000.0, display_unit="mm/N"),
    Param("force_rate", 0.0, 0.0, 0.05, "s", "k_d of eq. 4.7 (the force-rate term, -k_d x')", label="Force-rate damping"),
    Param("max_lead", 0.03, 0.005, 0.08, "m", "saturation of the target's lead over the wrist (anti-windup)",
          label="Largest lead", display_scale=100.0, display_unit="cm"),
    Param("decay", 0.5, 0.0, 5.0, "1/s", "rate at which the target falls back to the current pose", label="Decay"),
    Param("gain_orientation", 1.0, 0.2, 2.0, "rad/(N m s)", "wrist rotation speed per N m (eq. 4.13-4.16)",
          label="Wrist assistance"),
    Param("max_lead_orientation", 0.3, 0.05, 0.6, "rad", "saturation of the orientation target's lead",
          label="Largest wrist lead"),
    Param("gain_swivel", 0.5, 0.05, 1.0, "rad/(N m s)", "swivel speed per N m about the shoulder-wrist axis (eq. 4.24)",
          label="Elbow assistance"),
    Param("max_lead_swivel", 0.3, 0.05, 0.6, "rad", "saturation of the swivel target's lead", label="Largest elbow lead"),
) + _WEIGHTS + (
    Param("table_z", -0.45, -0.8, 0.3, "m", "height of a virtual table top (world frame, from the shoulder)",
          label="Virtual table height", display_scale=100.0, display_unit="cm"),
    Param("table_stiffness", 0.0, 0.0, 2000.0, "N/m", "stiffness of the virtual table top (0: none)",
          label="Virtual table stiffness"),
)
_VG = (
    Param("gain_near", 0.006, 0.002, 0.017, "m/(N s)", "the gain at the target (precision); ``gain`` far from it",
          label="Assistance near the target", display_scale=1000.0, display_unit="mm/s per N"),
    Param("near", 0.04, 0.0, 0.3, "m", "distance to the target within which the gain is ``gain_near``",
          label="Near the target", display_scale=100.0, display_unit="cm"),
    Param("far", 0.15, 0.05, 0.5, "m", "distance from which the gain is ``gain``", label="Far from the target",
          display_scale=100.0, display_unit="cm"),
    Param("fast", 0.25, 0.05, 1.0, "m/s", "hand speed at which the full gain applies anywhere", label="Fast hand"),
)


def _task_params(p: dict, variable: bool) -> np.ndarray:
    v = np.zeros(A.N_TASK_PARAMS)
    v[A.P_KI], v[A.P_KP], v[A.P_KD], v[A.P_MAXE], v[A.P_DECAY] = (p["gain"], p["compliance"], p["force_rate"],
                                                                  p["max_lead"], p["decay"])
    v[A.P_KO], v[A.P_MAXO], v[A.P_KS], v[A.P_MAXS] = (p["gain_orientation"], p["max_lead_orientation"],
                                                      p["gain_swivel"], p["max_lead_swivel"])
    v[A.P_W0:A.P_W0 + 4] = p["weight_upper"], p["weight_forearm"], p["weight_handle"], p["weight_tip"]
    v[A.P_TABLE_Z], v[A.P_TABLE_K] = p["table_z"], p["table_stiffness"]
    if variable:
        v[A.P_VG], v[A.P_KNEAR], v[A.P_VFAST] = 1.0, min(p["gain_near"], p["gain"]), p["fast"]
        v[A.P_DNEAR], v[A.P_DFAR] = p["near"], max(p["far"], p["near"] + 0.01)
    return v


def _task_init(variable: bool):
    def init(est, p: dict, data: dict):
        st = _State(est, _task_params(p, variable), A.N_TASK_STATE)
        if data.get("target_m") is not None:
            st.target[:] = data["target_m"]
        return st
    return init


def _task_step(st: _State, est, p: dict, data: dict, cmd: ModeCommand):
    fs = est.frames
    if _idle(st, est):
        A.task_reset_kernel(st.s, fs.links, fs.frames[est.tool_index, :3, :3], est.swivel_rad, est.q)
        cmd.hold_at(est.q, est.qd if est.enable and not est.brakes else _ZERO)
    else:
        ik = st.ik
        if not A.task_step_kernel(st.p, est.dt_s, est.wrench_world, fs.frames, est.sensor_index, est.tool_index,
                                  fs.links, fs.axes, est.q, est.qd, est.swivel_rad, st.target, ik.w, ik.pts,
                                  ik.tool0_inv, ik.branch, ik.lengths, st.lo, st.hi, st.s, st.q_des, st.qd_des):
            st.refused += 1
        cmd.hold_at(st.q_des, st.qd_des)
    cmd.gravity_support, cmd.friction_comp = p["gravity_support"], p["friction_comp"]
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
    v = np.zeros(A.N_JOINT_PARAMS)
    v[A.J_KI_ARM], v[A.J_KI_WRIST], v[A.J_KP], v[A.J_KD] = p["gain"], p["gain_wrist"], p["compliance"], p["force_rate"]
    v[A.J_MAXE], v[A.J_DECAY] = p["max_lead"], p["decay"]
    v[A.J_W0:A.J_W0 + 4] = p["weight_upper"], p["weight_forearm"], p["weight_handle"], p["weight_tip"]
    return _State(est, v, A.N_JOINT_STATE)


def _joint_step(st: _State, est, p: dict, data: dict, cmd: ModeCommand):
    if _idle(st, est):
        A.joint_reset_kernel(st.s, est.q)
        cmd.hold_at(est.q, est.qd if est.enable and not est.brakes else _ZERO)
    else:
        A.joint_step_kernel(st.p, est.dt_s, est.wrench_world, est.frames.jac, est.sensor_index, est.q, est.qd,
                            st.lo, st.hi, st.s, st.q_des, st.qd_des)
        cmd.hold_at(st.q_des, st.qd_des)
    cmd.gravity_support, cmd.friction_comp = p["gravity_support"], p["friction_comp"]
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
    v = np.zeros(A.N_HANDLE_PARAMS)
    v[A.H_M], v[A.H_D], v[A.H_K] = p["mass"], p["damping"], p["stiffness"]
    v[A.H_I], v[A.H_DR], v[A.H_KR], v[A.H_MAXE], v[A.H_DLS] = (p["inertia"], p["damping_rotation"],
                                                               p["stiffness_rotation"], p["max_lead"], 0.05)
    st = _State(est, v, A.N_HANDLE_STATE)
    st.handle = est.frames.c.index["handle_sensor"]
    return st


def _handle_step(st: _State, est, p: dict, data: dict, cmd: ModeCommand):
    fs = est.frames
    if _idle(st, est):
        A.handle_reset_kernel(st.s, fs.frames, st.handle, est.q)
        cmd.hold_at(est.q, est.qd if est.enable and not est.brakes else _ZERO)
    else:
        A.handle_step_kernel(st.p, est.dt_s, est.wrench_world, fs.frames, fs.jac, st.handle, est.q, est.qd, st.lo, st.hi,
                             st.s, st.q_des, st.qd_des)
        cmd.hold_at(st.q_des, st.qd_des)
    cmd.gravity_support, cmd.friction_comp = p["gravity_support"], p["friction_comp"]
    return st


_ZERO = np.zeros(7)
_ZERO.flags.writeable = False
_TARGET = DataParam("target_m", (3,), -2.0, 2.0, "m", "the active target's position (world frame), for the gain "
                    "schedule", required=False)

register(Mode("joint-admittance", "Joint-space admittance (4 sensors)",
              "The device moves the way the patient pushes: each sensor's wrench becomes joint torques through its "
              "Jacobian (eq. 4.25-4.31).", _JOINT + _SUPPORT, _joint_init, _joint_step))
register(Mode("task-admittance", "Task-space admittance (4 sensors)",
              "The device moves the way the patient pushes: the hand's position and orientation and the elbow's "
              "swivel follow the four sensors (eq. 4.1-4.24), through the inverse kinematics.",
              _TASK + _SUPPORT, _task_init(False), _task_step))
register(Mode("task-admittance-vg", "Task-space admittance, variable gain",
              "Task-space admittance whose assistance is high in free space and low near the target, for fast "
              "reaches and precise insertion (beyond the dissertation: its section 4.4).",
              _TASK + _VG + _SUPPORT, _task_init(True), _task_step, data=(_TARGET,)))
register(Mode("handle-admittance", "Handle admittance (1 sensor, baseline)",
              "A mass-damper at the handle only, as a single-sensor admittance controller does; the elbow is left "
              "free. For comparison with the four-sensor modes.", _HANDLE + _SUPPORT, _handle_init, _handle_step))


@__import__("controller.jit", fromlist=["warms"]).warms
def _warm() -> None:
    """Compile (or load) the admittance kernels before any loop ticks: each mode's step, active."""
    from controller.decoupling import Decoupler
    from controller.estimate import Estimate
    from controller.gravity import table_parameters
    from controller.model import arm
    from types import SimpleNamespace

    a = arm("right")
    est = Estimate(a, table_parameters(a), Decoupler(a).position_inv)
    z = np.zeros(7)
    sample = SimpleNamespace(t_s=0.0, angle_motor_rad=np.radians([10.0, 20.0, 0.0, 40.0, 0.0, 0.0, 0.0]),
                             velocity_motor_radps=z, enable=True, brakes_engaged=False,
                             wrenches_in_sensor=np.ones((4, 6)), emg_v=np.zeros((2, 7)))
    est.update(sample, 0.001)
    est.pressed, est.brakes, est.enable = False, False, True
    for name in ("joint-admittance", "task-admittance", "task-admittance-vg", "handle-admittance"):
        from controller.modes import get

        mode = get(name)
        p = mode.check_params({})
        st = mode.init(est, p, {})
        cmd = ModeCommand()
        for _ in range(2):  # the first tick resets, the second runs the law
            st = mode.step(st, est, p, {}, cmd)
