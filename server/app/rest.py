"""Bringing a patient's arm back to rest, the device carrying it: after a fault left it braked
where it stopped (a weak patient cannot hold a raised arm, and the next press in manual mode would
drop it), at the therapist's call on the Device page or by the headless protocol runner.

The ``pose`` mode moves to the rest posture (``controller.model.REST_Q_RAD``), a minimum-jerk
move whose fastest joint peaks at the mode's speed, only while the enable switch is held:
released, the arm brakes where it is (the loop's rule for every mode). The return ends when the
arm is at rest (every joint within ``RETURNED_RAD`` and still), at a fault, when someone picks
another mode, or after ``RETURN_TIMEOUT_S``; its outcome is a ``returned_to_rest`` event. On the
mock nobody's hand is on the switch, so ``hold_switch`` holds it for the return (the mock's
``hold_enable``); on the real device the therapist holds it.
"""

from __future__ import annotations

import asyncio

import numpy as np

from controller import model
from controller.errors import InputError

RETURN_TIMEOUT_S = 30.0  # the longest return: 0.3 rad/s over a joint's whole range takes 19 s
RETURNED_RAD, RETURNED_RADPS = 0.02, 0.05  # at rest: every joint this close to the rest pose, and still


def at_rest(snap: dict, rest_q_rad) -> bool:
    """The arm is carried (brakes off), within ``RETURNED_RAD`` of ``rest_q_rad`` and still."""
    return (snap.get("brakes") == 0.0 and max(abs(a - b) for a, b in zip(snap["q_rad"], rest_q_rad)) < RETURNED_RAD
            and max(abs(v) for v in snap["qd_radps"]) < RETURNED_RADPS)


def begin(srv, hold_switch: bool, rest_q_rad=model.REST_Q_RAD, timeout_s: float = RETURN_TIMEOUT_S) -> asyncio.Task:
    """Start the return on ``srv`` (a ``ClinicServer``, on its loop) and return the task that
    follows it to its end (its result: the ``returned_to_rest`` event's fields). Refused, before
    anything moves, on a two-arm device (the pose mode is one arm's) or with faults latched."""
    if len(srv.layout.sides) != 1:
        raise InputError("return to rest", f"is for one arm; this device has {len(srv.layout.sides)}",
                         "a one-arm device (on two arms, Hold pose carries each arm where it is)")
    faults = srv.snapshot().get("faults") or []
    if faults:
        raise InputError("return to rest", f"needs the faults reset first ({', '.join(map(str, faults))} latched)",
                         "no fault latched: Reset faults, then return to rest")
    rest = np.array(rest_q_rad, dtype=float)
    srv.set_mode("pose", data={"pose_rad": rest})
    if hold_switch:
        srv.device_call("hold_enable", True)
    return asyncio.ensure_future(_follow(srv, rest, hold_switch, timeout_s))


async def _follow(srv, rest: np.ndarray, hold_switch: bool, timeout_s: float) -> dict:
    stopped = None
    try:
        await srv.run_until(lambda s: (s.get("status") or {}).get("mode") == "pose", 1.0)

        def over(s):
            nonlocal stopped
            if s.get("faults"):
                stopped = "fault"
            elif (s.get("status") or {}).get("mode") != "pose":
                stopped = "mode changed"
            return stopped is not None or at_rest(s, rest)

        arrived = await srv.run_until(over, timeout_s) and stopped is None
        if not arrived and stopped is None:
            stopped = "timeout"
    finally:
        if hold_switch:
            srv.device_call("hold_enable", None)  # the patient's switch again
    await srv.run_for(0.1)
    outcome = {"arrived": arrived, "stopped": stopped, "faults": list(srv.snapshot().get("faults") or [])}
    srv.event("returned_to_rest", **outcome)
    return outcome


async def return_to_rest(srv, hold_switch: bool, rest_q_rad=model.REST_Q_RAD,
                         timeout_s: float = RETURN_TIMEOUT_S) -> dict:
    """``begin`` and wait for its end."""
    return await begin(srv, hold_switch, rest_q_rad, timeout_s)
