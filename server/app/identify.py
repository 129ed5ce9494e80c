"""Gravity identification on the running device (issue 14, build item 4; dissertation section 1.5.2).

The device alone (its cuffs and peg mounted, nobody strapped in) is moved through N poses by the
``pose`` mode and held at each; once it has settled, the joint torque the loop commands is the
torque that holds it against gravity (at rest the friction term vanishes and the PID's parts make
up whatever the model's feed-forward lacks). ``controller.gravity.identify`` fits the parameters
to those torques at the poses the encoders measured.

One procedure on ``ClinicServer`` for both devices: the real one (the realtime server; an
engineer holds the enable switch, and releasing it stops the arm where it is, which stops the
procedure) and the mock (simulated time; its switch held by ``MockDevice.hold_enable``). Each
joint's measurement noise, for the weighted fit, is the spread of its commanded torque over the
averaging window, floored at 1 mN m.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from controller import gravity as G
from controller import model, profile
from controller.errors import ExoError

SETTLE_S = 6.0  # three of the hold PID's integral time constants (k_p / k_i = 2 s): the creep, whose friction biases the torque, has died out
AVERAGE_S = 0.5
SPEED_RADPS = 0.3  # the pose mode's peak joint speed between poses
ARRIVED_RAD = 0.01  # every joint this close to the pose and slower than STILL_RADPS: arrived
STILL_RADPS = 0.02
ENABLE_WAIT_S = 120.0  # for the engineer to take the enable switch
POSE_MARGIN_RAD = 0.2  # away from the end stops, whose springs would carry part of the weight


class IdentificationError(ExoError):
    """The procedure could not measure a pose (the switch released, a fault, the pose not reached)."""


def poses(a: model.Arm, n: int, seed: int) -> np.ndarray:
    """``n`` poses drawn uniformly inside the joint limits shrunk by ``POSE_MARGIN_RAD``, in the
    order the procedure visits them (each the nearest to the last, from the first drawn)."""
    rng = np.random.default_rng(seed)
    lo = a.joint_limits_rad[:, 0] + POSE_MARGIN_RAD
    hi = a.joint_limits_rad[:, 1] - POSE_MARGIN_RAD
    todo = list(lo + (hi - lo) * rng.random((n, model.N_JOINTS)))
    out = [todo.pop(0)]
    while todo:  # the largest joint move decides a move's time: nearest by the max norm
        k = int(np.argmin([np.max(np.abs(p - out[-1])) for p in todo]))
        out.append(todo.pop(k))
    return np.array(out)


async def measure(server, targets: np.ndarray, speed_radps: float = SPEED_RADPS, settle_s: float = SETTLE_S,
                  average_s: float = AVERAGE_S, progress=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Move to each pose of ``targets`` (n, 7), settle, average: (measured q (n, 7), holding joint
    torque (n, 7) N m, its standard deviation over the window (n, 7)). Leaves the device in hold
    mode. ``progress(i, n)`` after each pose."""
    lay = server.layout.arm(0)
    window: list = []
    collecting = [False]

    def keep(row):
        if collecting[0]:
            window.append(row.copy())

    server.tick_hooks.append(keep)
    out_q, out_tau, out_sd = [], [], []
    try:
        if not await server.run_until(lambda s: s["enable"] and not s["brakes"], ENABLE_WAIT_S):
            raise IdentificationError(f"the enable switch was not held within {ENABLE_WAIT_S:g} s "
                                      f"({_why(server.snapshot())}); no pose measured")
        for i, target in enumerate(np.asarray(targets, dtype=float)):
            server.set_mode("pose", {"pose_rad": target}, speed=speed_radps)
            span = float(np.max(np.abs(target - server.latest[lay["q_rad"]])))
            reached = await server.run_until(lambda s: _arrived(s, target), profile.duration_s(span, speed_radps) + 10.0)
            if not reached:
                raise IdentificationError(f"pose {i + 1} of {len(targets)} was not reached "
                                          f"({_why(server.snapshot())}); {len(out_q)} poses measured")
            await server.run_for(settle_s)
            window.clear()
            collecting[0] = True
            await server.run_for(average_s)
            collecting[0] = False
            rows = np.array(window)
            if not len(rows) or np.any(rows[:, lay["faults"]] != 0) or np.any(rows[:, lay["brakes"]] != 0) \
                    or np.any(rows[:, lay["enable"]] < 0.5):
                raise IdentificationError(f"pose {i + 1} of {len(targets)}: the device faulted, braked or was "
                                          f"released while it was measured ({_why(server.snapshot())})")
            tau = rows[:, lay["tau_joint_nm"]]
            out_q.append(rows[:, lay["q_rad"]].mean(axis=0))
            out_tau.append(tau.mean(axis=0))
            out_sd.append(tau.std(axis=0))
            if progress is not None:
                progress(i + 1, len(targets))
    finally:
        server.tick_hooks.remove(keep)
        server.set_mode("hold")
    return np.array(out_q), np.array(out_tau), np.array(out_sd)


def _arrived(snap: dict, target: np.ndarray) -> bool:
    """Switch held, brakes off, no fault, every joint at the pose (``poses`` keeps them inside the
    limits the pose mode clamps to) and still."""
    q, qd = np.asarray(snap["q_rad"]), np.asarray(snap["qd_radps"])
    return bool(snap["enable"] and not snap["brakes"] and not snap["faults"]
                and np.max(np.abs(q - target)) < ARRIVED_RAD and np.max(np.abs(qd)) < STILL_RADPS)


def _why(snap: dict) -> str:
    if snap.get("faults"):
        return "fault: " + ", ".join(snap["faults"])
    if not snap.get("enable"):
        return "the enable switch is up"
    if snap.get("brakes"):
        return "the brakes are on"
    return "still moving or held short"


def noise_std(spread: np.ndarray) -> np.ndarray:
    """Each joint's torque measurement noise (7,): the median spread over the windows, at least 1 mN m."""
    return np.maximum(np.median(spread, axis=0), 1e-3)


def fit(a: model.Arm, q: np.ndarray, tau: np.ndarray, spread: np.ndarray) -> G.GravityFit:
    """The weighted least-squares fit of the measured holding torques."""
    return G.identify(a, q, tau, noise_std_nm=noise_std(spread))


def identify_can(device_config, n_poses: int, seed: int, data_dir, say=print) -> tuple[str, G.GravityFit]:
    """The real device (``serve``'s CAN configuration), the realtime server: the procedure above,
    the engineer holding the enable switch. Returns (the arm's side, the fit)."""
    from server.app.clinic import ClinicServer, ServerConfig

    async def run():
        cfg = ServerConfig(device="can", device_options={"config": str(device_config)}, realtime=True, data_dir=Path(data_dir))
        async with ClinicServer(cfg) as server:
            targets = poses(server.arm, n_poses, seed)
            server.set_mode("hold")
            say(f"{n_poses} poses, about {_minutes(targets):.0f} min: nobody strapped in, the cuffs and the peg mounted. "
                "Hold the enable switch; releasing it stops the arm where it is and ends the identification.")
            q, tau, sd = await measure(server, targets, progress=lambda i, n: say(f"pose {i} of {n} measured"))
            return server.arm.side, fit(server.arm, q, tau, sd)

    return asyncio.run(run())


def _minutes(targets: np.ndarray) -> float:
    moves = profile.duration_s(np.max(np.abs(np.diff(targets, axis=0)), axis=1), SPEED_RADPS)
    return (float(moves.sum()) + len(targets) * (SETTLE_S + AVERAGE_S + 1.0)) / 60.0


__all__ = ["IdentificationError", "measure", "poses", "fit", "identify_can"]
