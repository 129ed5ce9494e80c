"""Protocols as data: targets, order, repetitions, modes to compare, instructions.

A protocol is a TOML file (``protocols/builtin/*.toml`` ship; a therapist may write their own
and pass its path). Every value is checked on load; errors name the field and the range.

Keys: name, title, kind ("peg": approach, insert, withdraw; "touch": reach and come back),
repetitions, modes (treatment modes to compare, in order), rest_between_s, instructions (list of
lines shown to the patient), randomise (default true: each repetition visits every target once
in an order drawn from the recorded seed), interleave_modes (default false: each mode's trials in a
block, in the order of ``modes``; true: every repetition runs each mode x target condition once, in
an order drawn from the seed, as chapter 6's experiment), bilateral (default false: true for both
arms, the targets the unaffected arm's and the affected arm mirroring them, issue 18), sequence
(optional fixed order of target names), hand_free (default false; true for a touch that leaves the
hand's orientation to the patient, so that its own swivel habit sets the elbow: chapter 5's reaches),
insert_depth_m, standoff_m, and [targets.NAME] tables with position_floor_m (x right, y forward
from the shoulder, z up from the floor), hole_yaw_deg and roll_deg (see protocols/targets.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller import validate
from controller.errors import InputError
from protocols import targets as T

BUILTIN_DIR = Path(__file__).parent / "builtin"


@dataclass(frozen=True)
class Target:
    name: str
    position_floor_m: tuple
    hole_yaw_deg: float
    roll_deg: float

    def pose(self, device_height_m: float, side: str, standoff_m: float = 0.0) -> np.ndarray:
        """The tool pose at this target in the arm's world frame (shoulder origin)."""
        p = T.relative_to_shoulder(self.position_floor_m, device_height_m, side)
        axis = T.hole_axis(self.hole_yaw_deg, side)
        return T.peg_pose(p - standoff_m * axis, axis, math.radians(self.roll_deg), side)


@dataclass(frozen=True)
class Protocol:
    name: str
    title: str
    kind: str
    repetitions: int
    modes: tuple
    rest_between_s: float
    instructions: tuple
    targets: tuple  # of Target
    randomise: bool = True
    sequence: tuple = ()
    insert_depth_m: float = 0.02
    standoff_m: float = 0.04
    plates: bool = False  # the mock places the target plates (contact) where the holes are
    interleave_modes: bool = False
    bilateral: bool = False  # both arms: the targets are the unaffected arm's, the affected one mirrors them
    hand_free: bool = False  # a touch that leaves the hand's orientation to the patient (the targets' yaw and roll unused)
    source: str = ""

    def target(self, name: str) -> Target:
        for t in self.targets:
            if t.name == name:
                return t
        raise InputError("target", f"is {name!r}", ", ".join(t.name for t in self.targets))

    def order(self, rng: np.random.Generator) -> list[str]:
        """One repetition's visiting order."""
        names = list(self.sequence) if self.sequence else [t.name for t in self.targets]
        if self.randomise:
            names = [names[i] for i in rng.permutation(len(names))]
        return names

    def schedule(self, rng: np.random.Generator) -> list[tuple[str, int, int, str]]:
        """Every trial as (mode, repetition, index in the repetition, target), in running order:
        modes in blocks, or with ``interleave_modes`` the conditions shuffled within each repetition."""
        if not self.interleave_modes:
            return [(mode, rep, i, name) for mode in self.modes for rep in range(self.repetitions)
                    for i, name in enumerate(self.order(rng))]
        out = []
        for rep in range(self.repetitions):
            conditions = [(mode, name) for mode in self.modes for name in self.order(rng)]
            if self.randomise:
                conditions = [conditions[i] for i in rng.permutation(len(conditions))]
            out += [(mode, rep, i, name) for i, (mode, name) in enumerate(conditions)]
        return out

    def trials(self) -> int:
        return self.repetitions * len(self.modes) * (len(self.sequence) or len(self.targets))


def _hand_free(doc: dict, kind: str) -> bool:
    free = _boolean(doc.get("hand_free", False), "hand_free")
    if free and kind != "touch":
        raise InputError("hand_free", "is true for a peg protocol", "false (a peg goes in at the hole's orientation)")
    return free


def parse(doc: dict, source: str = "") -> Protocol:
    known = {"name", "title", "kind", "repetitions", "modes", "rest_between_s", "instructions", "targets",
             "randomise", "sequence", "insert_depth_m", "standoff_m", "plates", "interleave_modes", "bilateral",
             "hand_free"}
    for k in doc:
        if k not in known:
            raise InputError(k, "is not a protocol key", ", ".join(sorted(known)))
    name = doc.get("name")
    if not isinstance(name, str) or not name.replace("-", "").replace("_", "").isalnum():
        raise InputError("name", f"is {name!r}", "letters, digits, '-' and '_'")
    kind = validate.choice(doc.get("kind", "touch"), "kind", ("peg", "touch"))
    reps = validate.integer(doc.get("repetitions", 1), "repetitions", 1, 100)
    modes = doc.get("modes")
    if not isinstance(modes, list) or not modes or not all(isinstance(m, str) for m in modes):
        raise InputError("modes", f"is {modes!r}", "a non-empty list of treatment mode names")
    tdoc = doc.get("targets")
    if not isinstance(tdoc, dict) or not tdoc:
        raise InputError("targets", "is missing", "[targets.NAME] tables")
    tlist = []
    for tname, t in tdoc.items():
        where = f"targets.{tname}"
        if not isinstance(t, dict):
            raise InputError(where, f"is {t!r}", "a table")
        pos = validate.vector(t.get("position_floor_m"), f"{where}.position_floor_m", 3)
        if np.any(np.abs(pos[:2]) > 1.0) or not 0.2 <= pos[2] <= 1.8:
            raise InputError(f"{where}.position_floor_m", f"is {pos.tolist()}",
                             "x, y within 1 m of the shoulder and z 0.2 .. 1.8 m from the floor")
        tlist.append(Target(str(tname), tuple(pos), validate.scalar(t.get("hole_yaw_deg", 0.0), f"{where}.hole_yaw_deg",
                                                                     -180, 180, " deg"),
                            validate.scalar(t.get("roll_deg", 0.0), f"{where}.roll_deg", -180, 180, " deg")))
    seq = tuple(doc.get("sequence", ()))
    for s in seq:
        if s not in tdoc:
            raise InputError("sequence", f"names {s!r}", ", ".join(tdoc))
    instructions = doc.get("instructions", [])
    if not isinstance(instructions, list) or not all(isinstance(i, str) for i in instructions):
        raise InputError("instructions", f"is {instructions!r}", "a list of strings")
    return Protocol(
        name=name, title=str(doc.get("title", name)), kind=kind, repetitions=reps, modes=tuple(modes),
        rest_between_s=validate.scalar(doc.get("rest_between_s", 1.0), "rest_between_s", 0.0, 60.0, " s"),
        instructions=tuple(instructions), targets=tuple(tlist), randomise=_boolean(doc.get("randomise", True), "randomise"),
        sequence=seq, insert_depth_m=validate.scalar(doc.get("insert_depth_m", 0.02), "insert_depth_m", 0, 0.05, " m"),
        standoff_m=validate.scalar(doc.get("standoff_m", 0.04), "standoff_m", 0.0, 0.2, " m"),
        plates=_boolean(doc.get("plates", False), "plates"),
        interleave_modes=_boolean(doc.get("interleave_modes", False), "interleave_modes"),
        hand_free=_hand_free(doc, kind),
        bilateral=_boolean(doc.get("bilateral", False), "bilateral"), source=source)


def _boolean(value, name: str) -> bool:
    if not isinstance(value, bool):
        raise InputError(name, f"is {value!r}", "true or false")
    return value


def load(name_or_path: str | Path) -> Protocol:
    """A built-in protocol by name (``peg-in-hole``) or any TOML file by path."""
    doc, source = validate.toml_file(name_or_path, "protocol", BUILTIN_DIR, "protocol")
    return parse(doc, source)


def builtin() -> list[str]:
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def peg_target(number: int, device_height_m: float, side: str = "right", standoff_m: float = 0.0) -> np.ndarray:
    """Chapter 4's target ``number`` (1-6, from protocols/builtin/peg-in-hole.toml) as a tool
    pose; ``standoff_m`` > 0 stops short of the plate's face along the hole axis, < 0 goes in."""
    return load("peg-in-hole").target(str(number)).pose(device_height_m, side, standoff_m)
