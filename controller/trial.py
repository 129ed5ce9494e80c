"""What a trial asks of the patient, as data: the moves of one trial.

The protocol runner makes them; the mock's virtual patient acts them out (a real patient hears
the instruction instead). Here, below both, so that neither imports the other."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Move:
    """One part of a trial: a tool pose to reach (4x4, world) or ``None`` for the rest posture.
    duration_s: None = the patient's own pace; dwell_s: the stay afterwards; swivel_rad: None =
    the patient's own swivel habit, else the elbow's swivel scripted (eq. 1.10); hand_free: only the
    tool tip's position is the goal, the hand's orientation and the elbow along the way are the
    patient's own (chapter 5's touch: its habit, not the plate, sets the swivel)."""

    tool_pose: np.ndarray | None
    duration_s: float | None = None
    dwell_s: float = 0.0
    swivel_rad: float | None = None
    hand_free: bool = False
