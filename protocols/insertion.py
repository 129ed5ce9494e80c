"""Whether and when a peg trial put the peg into its hole (section 4.2), from the tip's path.

The hole is a point on the plate's face (``center_m``) and the unit insertion direction
(``axis``), both in the arm's world frame, as the runner records them with each trial. The peg is
in when its tip is at least ``INSERTED_DEPTH_M`` past the face and within the hole's radius of
its axis (the slot's; the mock's plate lets the peg in only there). The tip sensor's force at the
moment of insertion is what the patient felt going in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INSERTED_DEPTH_M = 0.01  # past the plate's face
HOLE_RADIUS_M = 0.008  # the mock's plates (server.sim.contact.Plate)


@dataclass(frozen=True)
class Insertion:
    inserted: bool
    t_from_press_s: float | None  # when the peg first went in
    depth_max_m: float  # the deepest the tip went past the face within the hole's radius (< 0: short of it)
    tip_force_n: float | None  # the tip sensor's force magnitude at insertion
    note: str  # in words, for the report: how it went in, or why it did not

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def insertion(t_s: np.ndarray, tip_m: np.ndarray, center_m, axis, tip_force_n: np.ndarray,
              hole_radius_m: float = HOLE_RADIUS_M) -> Insertion:
    """The trial's insertion from its ticks: times (n,), the tip's positions (n, 3) and the tip
    sensor's force magnitude (n,)."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    rel = np.asarray(tip_m, float) - np.asarray(center_m, float)
    depth = rel @ a
    off = np.linalg.norm(rel - depth[:, None] * a, axis=1)
    aligned = off <= hole_radius_m
    inside = aligned & (depth >= INSERTED_DEPTH_M)
    depth_max = float(depth[aligned].max()) if aligned.any() else float(depth.max())
    if inside.any():
        i = int(np.argmax(inside))
        return Insertion(True, float(t_s[i] - t_s[0]), depth_max, float(tip_force_n[i]),
                         f"in after {t_s[i] - t_s[0]:.2f} s, {depth_max * 100:.1f} cm deep, "
                         f"{tip_force_n[i]:.1f} N at the tip")
    near = depth > -0.05  # within 5 cm of the face
    if near.any() and not aligned[near].any():
        j = int(np.argmin(np.where(near, off, np.inf)))
        where = f"{depth[j] * 100:.1f} cm past the face" if depth[j] >= 0 else f"{-depth[j] * 100:.1f} cm short of it"
        note = (f"not in: the tip came within {off[j] * 1000:.0f} mm of the hole's axis (the hole's radius: "
                f"{hole_radius_m * 1000:.0f} mm), {where}")
    else:
        note = f"not in: the tip stopped {-depth_max * 100:.1f} cm short of the face" if depth_max < 0 else \
            f"not in: only {depth_max * 100:.1f} cm past the face (in needs {INSERTED_DEPTH_M * 100:.0f} cm)"
    return Insertion(False, None, depth_max, None, note)
