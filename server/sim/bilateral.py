"""The mock EXO-UL7 with both arms (issue 18): one virtual patient, its affected arm after its
TOML file (the side it names, its strength after the stroke), its unaffected arm strong.

Each arm is a whole ``MockDevice`` (its own physics, straps, sensors with their own bias and
noise, drives, brakes and faults) on one shared clock; the pair is one ``Device``
(``server.devices.pair.DevicePair``: a sample per arm, a command per arm, right then left).

The unaffected arm is the same person: the affected side's TOML with the side, the mouth point
and the misalignment mirrored, healthy strength (``unaffected_strength``), a plan-paced reach and
its own seed. The patient's intent (``perform``) goes to both arms: the unaffected arm does the
moves, the affected arm tries the mirrored moves as well as its strength allows, each timed as
the unaffected arm plans it (a patient in mirror therapy tries to move both arms together), or
rests (``affected_tries=False``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from controller import validate
from controller.mirror import mirror_pose_kernel, mirrored_swivel
from controller.errors import InputError
from controller.trial import Move
from server.devices.clock import SimClock, WallClock
from server.devices.pair import SIDES, DevicePair
from server.sim import config as patient_config
from server.sim.mock import MockDevice



def unaffected_config(cfg: patient_config.PatientConfig, strength: float = 1.0) -> patient_config.PatientConfig:
    """The patient's other arm: the side, the mouth point and the misalignment mirrored (x to the
    patient's right on either side), ``strength`` of a healthy adult's at every joint."""
    other = "left" if cfg.side == "right" else "right"
    mx, my, mz = cfg.mouth_m
    ax, ay, az = cfg.misalignment_m
    return replace(cfg, side=other, strength=(float(strength),) * 7, mouth_m=(-mx, my, mz),
                   misalignment_m=(-ax, ay, az), comfortable_force_n=0.0, seed=cfg.seed + 1,
                   description=f"{cfg.description} (the unaffected {other} arm)")


def mirrored_move(mv: Move) -> Move:
    """The same move for the other arm: its tool pose and a scripted swivel mirrored (controller.mirror)."""
    if mv.tool_pose is None:
        return mv
    out = np.zeros((4, 4))
    mirror_pose_kernel(np.ascontiguousarray(mv.tool_pose, dtype=float), out)
    return replace(mv, tool_pose=out, swivel_rad=None if mv.swivel_rad is None else mirrored_swivel(mv.swivel_rad))


class BilateralMock(DevicePair):
    """Both arms of the mock device with one patient. ``patient``: a shipped name, a TOML path or
    a ``PatientConfig`` (its side is the affected arm)."""

    def __init__(self, patient="p01_mild", clock=None, seed: int | None = None, shoulder_width_m: float = 0.40,
                 unaffected_strength: float = 1.0, affected_tries: bool = True, start_q=None):
        cfg = patient_config.load(patient) if isinstance(patient, str) else patient
        if cfg is None:
            raise InputError("patient", "is None", "a patient (the two-arm mock needs one)")
        width = validate.scalar(shoulder_width_m, "shoulder_width_m", 0.2, 0.7, " m")
        strength = validate.scalar(unaffected_strength, "unaffected_strength", 0.3, 1.5)
        self.clock = clock if clock is not None else SimClock()
        self.cfg = cfg
        other = "left" if cfg.side == "right" else "right"
        cfgs = {cfg.side: cfg, other: unaffected_config(cfg, strength)}
        base = cfg.seed if seed is None else int(seed)
        super().__init__({side: MockDevice(cfgs[side], clock=self.clock, seed=base + (0 if side == cfg.side else 1),
                                           start_q=start_q) for side in SIDES}, cfg.side, width)
        # one person's habit on both sides: the unaffected arm's swivel habit is the mirror image of
        # the affected one's (its personal offset was drawn from its own seed): an offset d -> -d,
        # a constant swivel phi -> pi - phi (controller.mirror)
        af, ua = self.affected.patient, self.unaffected.patient
        ua.swivel_rad = mirrored_swivel(af.swivel_rad) if cfg.swivel_habit == "constant" else -af.swivel_rad
        ua.habit.swivel_rad = ua.swivel_rad
        self.affected_tries = bool(affected_tries)

    @property
    def affected(self) -> MockDevice:
        return self.devices[self.affected_side]

    @property
    def unaffected(self) -> MockDevice:
        return self.devices[self.unaffected_side]

    def sync_enable(self) -> None:
        """A passive affected hand cannot hold its switch: it follows the other hand's (before each step)."""
        if not self.affected_tries:
            self.affected.enable_override = bool(self.unaffected.patient.enable)

    def read(self) -> list:
        self.sync_enable()
        return super().read()

    # ------------------------------------------------------------------ mock-only extras
    def perform(self, moves: list[Move]) -> float:
        """The patient's intent: ``moves`` for the unaffected arm (its own frame), the mirrored
        moves tried with the affected arm (unless ``affected_tries`` is off). Returns the planned end."""
        end = self.unaffected.perform(list(moves))
        if self.affected_tries:  # one intent, one clock: each mirrored move timed as the unaffected arm plans it
            timed = [replace(mirrored_move(mv), duration_s=seg.duration)
                     for mv, seg in zip(moves, self.unaffected.patient.segments)]
            end = max(end, self.affected.perform(timed))
        return end

    def inject(self, kind: str, index: int | None = None, arm: str | None = None) -> None:
        """A fault on one arm (``arm``: right or left; default the affected one); see ``MockDevice.inject``."""
        side = self.affected_side if arm is None else validate.choice(arm, "arm", SIDES)
        self.devices[side].inject(kind, index)

    def truth(self) -> dict:
        return {s: self.devices[s].truth() for s in SIDES}


def wall_clock_pair(**kwargs) -> BilateralMock:
    return BilateralMock(clock=WallClock(), **kwargs)
