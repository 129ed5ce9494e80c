"""The layout of one tick as a float64 row: what the loop produces, the recorder writes and the
metrics read. Shared data, no logic: here so that the real-time core, the recorder and the
protocols use one definition.

A row has the tick's own fields and, per arm, that arm's block. With one arm (the default) the
arm's fields carry their plain names (``q_rad``), as every recording before the per-arm layout
did; with several, each is prefixed with the arm's side (``left.q_rad``). The layout is written
into each recording (channel metadata) with the arms and the mode index -> name map, so that a
file decodes with no knowledge of the process that wrote it.
"""

from __future__ import annotations

TICK_COMMON_FIELDS = (("t_s", 1), ("period_s", 1), ("lateness_s", 1), ("mode", 1), ("compute_s", 1), ("io_s", 1))
# (the scalars first and together: the loop writes them in one assignment)
ARM_FIELDS = (
    ("seq", 1), ("enable", 1), ("brakes", 1), ("faults", 1), ("swivel_rad", 1),
    ("q_rad", 7), ("qd_radps", 7), ("q_des_rad", 7), ("tau_joint_nm", 7), ("tau_motor_nm", 7), ("wrench", 24),
    ("elbow_m", 3), ("wrist_m", 3), ("tool_m", 3),
)


def arm_field(name: str, side: str, n_arms: int) -> str:
    """The column name of an arm's field: plain with one arm, ``side.name`` with several."""
    return name if n_arms == 1 else f"{side}.{name}"


class TickLayout:
    def __init__(self, fields, sides: tuple = ("right",)):
        self.fields = tuple((str(n), int(w)) for n, w in fields)
        self.sides = tuple(sides)
        self.slices = {}
        i = 0
        for name, width in self.fields:
            self.slices[name] = slice(i, i + width) if width > 1 else i
            i += width
        self.size = i

    @classmethod
    def for_arms(cls, sides: tuple = ("right",)) -> "TickLayout":
        n = len(sides)
        fields = list(TICK_COMMON_FIELDS)
        for side in sides:
            fields += [(arm_field(name, side, n), width) for name, width in ARM_FIELDS]
        if n > 1:
            fields.append(("arm_distance_m", 1))  # the smallest distance between the arms' links
        return cls(fields, sides)

    def arm(self, index: int) -> dict:
        """The arm's fields by their plain names -> slices (or indices) of the row."""
        n, side = len(self.sides), self.sides[index]
        return {name: self.slices[arm_field(name, side, n)] for name, _ in ARM_FIELDS
                if arm_field(name, side, n) in self.slices}

    def describe(self) -> list:
        return [[name, width] for name, width in self.fields]


TICK_LAYOUT = TickLayout.for_arms(("right",))
