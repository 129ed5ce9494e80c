"""Treatment modes as step functions, and the registry the server and the UI list them from.

A mode reads the arm's estimate of the tick (``controller.estimate.Estimate``: joint state,
frames and sensor Jacobians, world wrenches, gravity torque, swivel, EMG envelopes, the enable
switch and its edges, the brakes) and fills a ``ModeCommand``: desired joint angles for the
joint PID (or none), feed-forward torque, how much gravity support and friction compensation to
add, the PID's stiffness scale. ``init(est, params, data) -> state`` runs at the mode's first
tick; ``step(state, est, params, data, cmd) -> state`` every tick after, writing ``cmd`` (reset
to "no effort" before each call). A mode keeps what it integrates in its state, and should reset
it at a press of the enable switch (``est.pressed``) and hold it while braked (``est.brakes``).

Parameters come in two kinds, both declared in the registry entry so that the UI and the server
know them without knowing the mode: scalar ``Param`` with bounds (the UI generates a control for
each), and ``DataParam``: arrays that do not fit a number field, such as a patient's fitted
mouth point or muscle parameters, which the server takes from the patient store (``source``: the
kind of fit) and sends with the mode command to the loop's process.

Modes here (section 1.5):
- ``manual``: no control effort beyond the configured gravity support and friction
  compensation (0 by default: the patient back-drives the device, as chapter 4's manual mode).
- ``gravity``: gravity compensation only (with some friction compensation).
- ``hold``: PID hold of the pose the device had when the mode started.
- ``pose``: the device alone moved to a given pose at a bounded speed and held (identification).
- the admittance modes of chapter 4 (``controller.admittance.modes``): ``joint-admittance``,
  ``task-admittance``, ``task-admittance-vg``, ``handle-admittance``;
- chapter 6's ``emg-admittance`` (``controller.emg.mode``);
- ``mirror`` (``controller.mirror_mode``): mirror therapy on a two-arm device.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from controller import profile, validate
from controller.errors import InputError

N_JOINTS = 7


@dataclass(frozen=True)
class Param:
    name: str
    default: float
    lower: float
    upper: float
    unit: str = ""
    description: str = ""
    label: str = ""  # as a therapist says it ("Weight support"); the engineering name is ``name``
    display_scale: float = 1.0  # shown value = value * display_scale (a fraction shown in percent: 100)
    display_unit: str = ""  # the shown value's unit ("%"); ``unit`` is the engineering one

    def check(self, value) -> float:
        return validate.scalar(value, self.name, self.lower, self.upper, f" {self.unit}" if self.unit else "")


@dataclass(frozen=True)
class DataParam:
    """An array parameter: ``shape`` (a dimension of -1 takes any length), finite values within
    [lower, upper]; ``source``: the kind of a patient's fit in the store that provides it."""

    name: str
    shape: tuple
    lower: float = -np.inf
    upper: float = np.inf
    unit: str = ""
    description: str = ""
    source: str = ""
    required: bool = True

    def check(self, value) -> np.ndarray:
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(self.name, f"is not numeric ({type(value).__name__})", self._allowed()) from None
        if arr.ndim != len(self.shape) or any(s != -1 and s != n for s, n in zip(self.shape, arr.shape)):
            raise InputError(self.name, f"has shape {arr.shape}", self._allowed())
        if not np.all(np.isfinite(arr)) or np.any(arr < self.lower) or np.any(arr > self.upper):
            raise InputError(self.name, "has a value outside its range or not finite", self._allowed())
        arr.flags.writeable = False
        return arr

    def _allowed(self) -> str:
        shape = " x ".join("n" if s == -1 else str(s) for s in self.shape)
        return f"an array of shape ({shape}) with finite values in [{self.lower:g}, {self.upper:g}]{self.unit and ' ' + self.unit}"


class ModeCommand:
    """What a mode asks of the joint control this tick (a preallocated, reused buffer)."""

    def __init__(self):
        self.q_des = np.zeros(N_JOINTS)
        self.qd_des = np.zeros(N_JOINTS)
        self.tau_ff = np.zeros(N_JOINTS)
        self.clear()

    def reset(self) -> None:
        """No effort: no desired pose, no support (the joint control zeroes ``tau_ff`` after
        each use; ``clear`` zeroes it here too)."""
        self.has_q_des = False
        self.has_qd_des = False
        self.gravity_support = 0.0
        self.friction_comp = 0.0
        self.stiffness_scale = 1.0
        self.fault: tuple | None = None  # (code, message): the mode asks for the safe state (``request_fault``)

    def clear(self) -> None:
        self.reset()
        self.tau_ff.fill(0.0)

    def request_fault(self, code: str, message: str) -> None:
        """The mode found a hazard of its own (the mirror's strap force past its backstop): the
        core latches ``code`` on this arm's supervisor in this tick (the safe state)."""
        self.fault = (code, message)

    def hold_at(self, q_des, qd_des=None) -> None:
        """Track q_des (and qd_des, else zero velocity) with the joint PID."""
        self.q_des[:] = q_des
        self.has_q_des = True
        if qd_des is not None:
            self.qd_des[:] = qd_des
            self.has_qd_des = True


@dataclass(frozen=True)
class Mode:
    name: str
    title: str
    description: str
    params: tuple
    init: Callable[..., Any]
    step: Callable[..., Any]
    data: tuple = ()  # of DataParam
    bilateral: bool = False  # needs both arms (the mirror mode): a one-arm device refuses it
    rule: Callable[[dict], None] | None = None  # a bound across parameters, after each is checked on its own

    def defaults(self) -> dict:
        return {p.name: p.default for p in self.params}

    def check_params(self, values: dict | None) -> dict:
        """Defaults overlaid with ``values``; each checked against its bounds."""
        values = dict(values or {})
        known = {p.name: p for p in self.params}
        for k in values:
            if k not in known:
                raise InputError(f"{self.name}.{k}", "is not a parameter of this mode",
                                 ", ".join(known) or "no parameters")
        checked = {p.name: p.check(values.get(p.name, p.default)) for p in self.params}
        if self.rule is not None:
            self.rule(checked)
        return checked

    def check_data(self, values: dict | None) -> dict:
        """The array parameters, each checked; a required one that is missing is refused."""
        values = dict(values or {})
        known = {d.name: d for d in self.data}
        for k in values:
            if k not in known:
                raise InputError(f"{self.name}.{k}", "is not a data parameter of this mode",
                                 ", ".join(known) or "no data parameters")
        out = {}
        for d in self.data:
            if d.name in values and values[d.name] is not None:
                out[d.name] = d.check(values[d.name])
            elif d.required:
                kind, _, key = d.source.partition(".")
                raise InputError(f"{self.name}.{d.name}", "is missing" + (
                    f" (no accepted '{kind}' fit with {key or 'it'} for this patient)" if d.source else ""),
                                 d._allowed())
        return out

    def describe(self) -> dict:
        return {"name": self.name, "title": self.title, "description": self.description,
                "params": [p.__dict__ for p in self.params],
                "data": [{"name": d.name, "shape": list(d.shape), "unit": d.unit, "description": d.description,
                          "source": d.source, "required": d.required} for d in self.data]}


REGISTRY: dict[str, Mode] = {}


def register(mode: Mode) -> Mode:
    REGISTRY[mode.name] = mode
    return mode


def get(name: str) -> Mode:
    if name not in REGISTRY:
        raise InputError("mode", f"is {name!r}", ", ".join(sorted(REGISTRY)))
    return REGISTRY[name]


_WEIGHT = dict(label="Weight support", display_scale=100.0, display_unit="%")
_FRICTION_LABEL = dict(label="Friction help", display_scale=100.0, display_unit="%")
_GRAVITY = Param("gravity_support", 0.0, 0.0, 1.0, "", "fraction of the device's weight the motors carry", **_WEIGHT)
_FRICTION = Param("friction_comp", 0.0, 0.0, 1.0, "", "fraction of the modelled joint friction compensated",
                  **_FRICTION_LABEL)


# the support of every mode that moves with the patient (gravity compensation, the admittance modes)
SUPPORT = (Param("gravity_support", 1.0, 0.5, 1.0, "", "fraction of the device's weight the motors carry", **_WEIGHT),
           Param("friction_comp", 0.5, 0.0, 1.0, "", "fraction of the modelled joint friction compensated",
                 **_FRICTION_LABEL))


def support(cmd: ModeCommand, p: dict) -> None:
    """The weight support and friction compensation of ``SUPPORT`` (or manual's) into the command."""
    cmd.gravity_support = p["gravity_support"]
    cmd.friction_comp = p["friction_comp"]


def _no_state(est, p: dict, data: dict):
    return None


def _manual_step(state, est, p: dict, data: dict, cmd: ModeCommand):
    support(cmd, p)
    return state


def _hold_init(est, p: dict, data: dict):
    return est.q.copy()


def _hold_step(state, est, p: dict, data: dict, cmd: ModeCommand):
    cmd.hold_at(state, ZERO_7)
    cmd.gravity_support = 1.0
    cmd.stiffness_scale = p["stiffness"]
    return state


ZERO_7 = np.zeros(N_JOINTS)
ZERO_7.flags.writeable = False


register(Mode("manual", "Manual (back-driven)",
              "No control effort: the patient moves the device, optionally with some of its weight and friction "
              "taken by the motors.", (_GRAVITY, _FRICTION), _no_state, _manual_step))
register(Mode("gravity", "Gravity compensation",
              "The motors carry the device's weight; the patient moves it against friction and inertia only.",
              SUPPORT, _no_state, _manual_step))
register(Mode("hold", "Hold pose",
              "The device holds the pose it had when the mode started (joint PID, gravity compensated).",
              (Param("stiffness", 1.0, 0.1, 1.0, "", "scale of the joint PID gains", label="Holding stiffness",
                     display_scale=100.0, display_unit="%"),), _hold_init, _hold_step))


# ------------------------------------------------------------------ pose (the device alone: identification)
GOAL_MARGIN_RAD = 0.05  # the pose mode's goal is kept this far inside every joint's limits


class _Pose:
    """The pose mode's plan: a minimum-jerk move in joint space from ``start`` to ``goal``."""

    def __init__(self, q: np.ndarray, goal):
        self.given = goal is not None  # without a pose: hold where the arm is (at each press)
        self.start, self.goal = q.copy(), np.array(goal if goal is not None else q, dtype=float)
        self.span, self.q_des, self.qd_des = np.zeros(N_JOINTS), np.zeros(N_JOINTS), np.zeros(N_JOINTS)
        self.t_s, self.duration_s = 0.0, 0.0


def _pose_init(est, p: dict, data: dict):
    lim = np.asarray(est.arm.joint_limits_rad)
    goal = data.get("pose_rad")
    st = _Pose(est.q, None if goal is None else np.clip(goal, lim[:, 0] + GOAL_MARGIN_RAD, lim[:, 1] - GOAL_MARGIN_RAD))
    _pose_plan(st, est.q, p)
    return st


def _pose_plan(st: _Pose, q: np.ndarray, p: dict) -> None:
    """From ``q``, a minimum-jerk move whose fastest joint peaks at ``speed``."""
    st.start[:] = q
    if not st.given:
        st.goal[:] = q
    np.subtract(st.goal, q, out=st.span)
    st.t_s = 0.0
    st.duration_s = max(profile.duration_s(float(np.max(np.abs(st.span))), p["speed"]), 1e-3)


def _pose_step(st: _Pose, est, p: dict, data: dict, cmd: ModeCommand):
    if est.brakes or not est.enable or est.pressed:  # a press starts the move again from where the arm is
        _pose_plan(st, est.q, p)
        cmd.hold_at(est.q, ZERO_7)
    else:
        st.t_s += est.dt_s
        x, v, _ = profile.minimum_jerk(st.t_s / st.duration_s)
        np.multiply(st.span, x, out=st.q_des)
        st.q_des += st.start
        np.multiply(st.span, v / st.duration_s, out=st.qd_des)
        cmd.hold_at(st.q_des, st.qd_des)
    cmd.gravity_support = 1.0
    return st


register(Mode("pose", "Move to a pose",
              "The device moves to a joint pose at a bounded speed and holds it there, only while the "
              "enable switch is held: the device alone for gravity identification (exo-clinic "
              "identify-gravity), a patient's arm back to rest (Device page: Bring the arm to rest). "
              "Chosen here it holds where the arm is.",
              (Param("speed", 0.3, 0.05, 0.5, "rad/s", "the fastest joint's peak speed on the way to the pose",
                     label="Speed"),),
              _pose_init, _pose_step,
              data=(DataParam("pose_rad", (N_JOINTS,), -np.pi, np.pi, "rad",
                              "the joint angles to move to (kept inside the joint limits; none: hold where it is)",
                              required=False),)))

from controller.admittance import modes as _admittance  # noqa: E402,F401  (registers chapter 4's modes)
from controller import mirror_mode as _mirror  # noqa: E402,F401  (registers the mirror mode)
