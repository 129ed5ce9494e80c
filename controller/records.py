"""The layout of one tick as a float64 row: what the loop produces, the recorder writes and the
metrics read. Shared data, no logic: here so that both the server and the protocols use one
definition."""

from __future__ import annotations

# One tick as a float64 row: (name, width).
TICK_FIELDS = (
    ("t_s", 1), ("seq", 1), ("period_s", 1), ("lateness_s", 1), ("compute_s", 1), ("io_s", 1),
    ("q_rad", 7), ("qd_radps", 7), ("q_des_rad", 7), ("tau_joint_nm", 7), ("tau_motor_nm", 7),
    ("wrench", 24), ("enable", 1), ("brakes", 1), ("mode", 1), ("faults", 1),
    ("elbow_m", 3), ("wrist_m", 3), ("tool_m", 3),
)


class TickLayout:
    def __init__(self, fields=TICK_FIELDS):
        self.fields = fields
        self.slices = {}
        i = 0
        for name, width in fields:
            self.slices[name] = slice(i, i + width) if width > 1 else i
            i += width
        self.size = i

    def describe(self) -> list:
        return [[name, width] for name, width in self.fields]


TICK_LAYOUT = TickLayout()
