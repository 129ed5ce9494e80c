"""Treatment modes as pure step functions, and the registry the server and the UI list them from.

A mode turns the tick's inputs (joint state, kinematics, wrenches, EMG) into a ``ModeOutput``:
desired joint angles for the joint PID (or none), feed-forward torque, and how much gravity
support and friction compensation to add. Later modes (admittance, swivel, EMG, mirror) register
themselves the same way; the UI shows every registered mode with its parameters and their
bounds, without knowing them in advance.

Modes here (section 1.5):
- ``manual``: no control effort beyond the configured gravity support and friction
  compensation (0 by default: the patient back-drives the device, as chapter 4's manual mode).
- ``gravity``: gravity compensation only (with some friction compensation).
- ``hold``: PID hold of the pose the device had when the mode started.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from controller import validate
from controller.errors import InputError


@dataclass(frozen=True)
class Param:
    name: str
    default: float
    lower: float
    upper: float
    unit: str = ""
    description: str = ""

    def check(self, value) -> float:
        return validate.scalar(value, self.name, self.lower, self.upper, f" {self.unit}" if self.unit else "")


@dataclass(frozen=True, eq=False)
class ModeInput:
    t_s: float
    dt_s: float
    q: np.ndarray
    qd: np.ndarray
    fk: Any  # controller.kinematics.Forward
    wrenches_world: np.ndarray  # (4, 6) [f; tau] at each sensor origin, world frame
    emg_v: np.ndarray
    arm: Any


@dataclass(frozen=True, eq=False)
class ModeOutput:
    q_des: np.ndarray | None = None
    qd_des: np.ndarray | None = None
    tau_ff_nm: np.ndarray = field(default_factory=lambda: np.zeros(7))
    gravity_support: float = 0.0
    friction_comp: float = 0.0
    stiffness_scale: float = 1.0


@dataclass(frozen=True)
class Mode:
    name: str
    title: str
    description: str
    params: tuple
    init: Callable[[ModeInput, dict], Any]
    step: Callable[[Any, ModeInput, dict], tuple]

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
        return {p.name: p.check(values.get(p.name, p.default)) for p in self.params}

    def describe(self) -> dict:
        return {"name": self.name, "title": self.title, "description": self.description,
                "params": [p.__dict__ for p in self.params]}


REGISTRY: dict[str, Mode] = {}


def register(mode: Mode) -> Mode:
    REGISTRY[mode.name] = mode
    return mode


def get(name: str) -> Mode:
    if name not in REGISTRY:
        raise InputError("mode", f"is {name!r}", ", ".join(sorted(REGISTRY)))
    return REGISTRY[name]


_GRAVITY = Param("gravity_support", 0.0, 0.0, 1.0, "", "fraction of the device's weight the motors carry")
_FRICTION = Param("friction_comp", 0.0, 0.0, 1.0, "", "fraction of the modelled joint friction compensated")


def _manual_step(state, inp: ModeInput, p: dict):
    return state, ModeOutput(gravity_support=p["gravity_support"], friction_comp=p["friction_comp"])


def _hold_init(inp: ModeInput, p: dict):
    return inp.q.copy()


def _hold_step(state, inp: ModeInput, p: dict):
    return state, ModeOutput(q_des=state, qd_des=np.zeros(7), gravity_support=1.0,
                             friction_comp=0.0, stiffness_scale=p["stiffness"])


register(Mode("manual", "Manual (back-driven)",
              "No control effort: the patient moves the device, optionally with some of its weight and friction "
              "taken by the motors.", (_GRAVITY, _FRICTION), lambda inp, p: None, _manual_step))
register(Mode("gravity", "Gravity compensation",
              "The motors carry the device's weight; the patient moves it against friction and inertia only.",
              (Param("gravity_support", 1.0, 0.5, 1.0, "", "fraction of the device's weight the motors carry"),
               Param("friction_comp", 0.5, 0.0, 1.0, "", "fraction of the modelled joint friction compensated")),
              lambda inp, p: None, _manual_step))
register(Mode("hold", "Hold pose",
              "The device holds the pose it had when the mode started (joint PID, gravity compensated).",
              (Param("stiffness", 1.0, 0.1, 1.0, "", "scale of the joint PID gains"),), _hold_init, _hold_step))
