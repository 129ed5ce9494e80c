"""The ``mirror`` mode (issue 18): mirror therapy on a two-arm device. The patient moves the
unaffected arm; the affected arm is moved to the pose mirrored about the sagittal plane.

- The unaffected arm (the leader): task-space admittance at its defaults (the device follows its
  push, ``controller.admittance``), or gravity compensation alone (``leader`` = 0).
- The affected arm: its target is the leader's hand pose and swivel mirrored (``controller.mirror``:
  the leader's joint angles, which are that pose on the mirror-image arm), each tick; the joint PID pulls it there at
  ``stiffness`` (a scale of the PID's gains), with the leader's joint rates as its velocity
  reference, approached at ``max_speed`` at most. A joint whose mirrored angle is past this arm's
  limits waits at the limit (2 degrees inside), the others follow; a target that would bring the
  arms' links closer than ``min_distance`` is not taken: the arm goes on to the last mirrored
  pose it took and stays.
- A force limit at each of the affected arm's straps: above 60 % of ``strap_force_limit`` the
  pull eases (the target moves toward where the arm is, in proportion), at the limit it is zero;
  it eases from all to none in GOVERNOR_EASE_S at the fastest, keeping GOVERNOR_DAMPING of the
  PID's damping, and returns over GOVERNOR_RECOVER_S. The patient's own push on the affected arm therefore still moves it (it may lead; the report
  counts each arm's work). The backstop: a strap force over STRAP_FAULT_FACTOR x the limit for
  STRAP_FAULT_S (with no pull left, only a sensor lying or a hazard outside the mode does that)
  latches ``strap_force``: both arms to the safe state.
- Either arm idle (braked, its enable switch up, or just pressed): the affected arm holds where
  it is and starts afresh from there; after the brakes release its pull ramps up over
  SOFT_START_S (as the admittance modes' gains do).

The core (``server.realtime.loop``) gives each arm's estimate its ``peer`` (the other arm's, of
the same tick), ``affected`` and ``shoulder_in_trunk_m``; a one-arm device refuses this mode.
"""

from __future__ import annotations

import math

import numpy as np

from controller import jit
from controller import mirror as MI
from controller.modes import SUPPORT, ZERO_7, Mode, ModeCommand, Param, get, register, support

SOFT_START_S = 0.5
GOVERNOR_SOFT = 0.6  # the pull eases from this fraction of the strap force limit
GOVERNOR_RECOVER_S = 0.2
GOVERNOR_DAMPING = 0.3  # the share of the PID's damping kept as the pull eases (the arm's own swing damped)
GOVERNOR_EASE_S = 0.05  # the pull eases from all to none in this time at the fastest (at once, the
                        # governor and a passive arm's stiffness rang, and its wrist sprang back too fast)
TARGET_MARGIN_RAD = math.radians(2.0)  # the target stays this far inside the joint limits
STRAP_FAULT_FACTOR = 1.25  # the backstop: a strap force this far past the limit ...
STRAP_FAULT_S = 0.02  # ... this long: the fault

PARAMS = (
    Param("leader", 1.0, 0.0, 1.0, "", "how the device moves the unaffected arm: 1 task-space admittance (it follows "
          "the patient's push), 0 gravity compensation only", label="Unaffected arm assisted (1 yes, 0 no)"),
    Param("stiffness", 3.0, 0.3, 3.0, "", "scale of the joint PID gains that pull the affected arm to the mirrored "
          "pose", label="Mirror stiffness", display_scale=100.0, display_unit="%"),
    Param("strap_force_limit", 50.0, 20.0, 75.0, "N", "the largest force the device may cause at any of the affected "
          "arm's straps: the pull eases from 60 % of it and is zero at it; 125 % for 20 ms is a fault",
          label="Strap force limit"),
    Param("max_speed", 2.5, 0.2, 3.0, "rad/s", "the fastest the affected arm's target moves (each joint): a start "
          "away from the mirrored pose is met at this speed", label="Largest mirror speed"),
    Param("min_distance", 0.15, 0.12, 0.4, "m", "the closest the mirrored target may bring the two arms' links "
          "(centre lines)", label="Arms' clearance", display_scale=100.0, display_unit="cm"),
) + SUPPORT


S_GOVERNOR, S_RELEASED, S_STRAP, S_VALID, S_REFUSED, S_OVER, N_STATE = 0, 1, 2, 3, 4, 5, 6


@jit.kernel
def backstop_kernel(wrench_world, s, limit_n, dt_s) -> bool:
    """The largest strap force (upper-arm cuff, forearm cuff, handle) into s[S_STRAP] and the
    backstop's count: True once it has been over STRAP_FAULT_FACTOR x ``limit_n`` for STRAP_FAULT_S."""
    strap = 0.0
    for k in range(3):
        f = math.sqrt(wrench_world[k, 0] ** 2 + wrench_world[k, 1] ** 2 + wrench_world[k, 2] ** 2)
        if f > strap:
            strap = f
    s[S_STRAP] = strap
    s[S_OVER] = s[S_OVER] + dt_s if strap > STRAP_FAULT_FACTOR * limit_n else 0.0
    return s[S_OVER] >= STRAP_FAULT_S - 1e-9


@jit.kernel
def follow_kernel(status, leader_moving, q_new, peer_q, peer_qd, wrench_world, q, qd, q_mirror, qd_mirror, q_target,
                  qd_target, s, max_step, limit_n, dt_s, q_des, qd_des) -> bool:
    """The affected arm's tick after ``mirror.mirror_target_kernel`` gave ``status``:

    - a target taken (``q_new``, the leader's rate ``peer_qd`` where not clamped) becomes the mirrored goal; a
      refused one, or a leader that stopped, leaves the last goal, still;
    - the target moves to the goal by at most ``max_step`` per joint (a start away from it is
      met at a bounded speed), with the goal's rate (the bounded step's while catching up);
    - the governor: the largest strap force (upper-arm cuff, forearm cuff, handle) against
      ``limit_n``, easing from GOVERNOR_SOFT of it (from all to none in GOVERNOR_EASE_S at the
      fastest) and recovering over GOVERNOR_RECOVER_S; with the soft start after the brakes'
      release it is the pull's share;
    - the pull: q_des = q + share (q_target - q), qd_des = qd + share (qd_target - qd) - (1 -
      share) GOVERNOR_DAMPING qd (at share 0 the PID does not pull and damps the arm's own motion
      at GOVERNOR_DAMPING; its integral, bounded, stays: removing it at once let a passive arm's
      wrist spring back past the velocity limit).

    Returns True when the strap force has been over STRAP_FAULT_FACTOR x ``limit_n`` for
    STRAP_FAULT_S (the backstop).
    s: [governor, seconds since released, strap force (N), goal valid, refused ticks, seconds over
    the backstop]."""
    n = q.shape[0]
    if leader_moving and status == 0:
        for j in range(n):
            q_mirror[j] = q_new[j]
            qd_mirror[j] = peer_qd[j] if q_new[j] == peer_q[j] else 0.0  # a joint waiting at its limit: still
        s[S_VALID] = 1.0
    else:
        if leader_moving:
            s[S_REFUSED] += 1.0
        for j in range(n):
            qd_mirror[j] = 0.0
    if s[S_VALID] != 0.0:
        for j in range(n):
            gap = q_mirror[j] - q_target[j]
            if abs(gap) <= max_step:
                q_target[j] = q_mirror[j]
                qd_target[j] = qd_mirror[j]
            else:
                step = max_step if gap > 0.0 else -max_step
                q_target[j] += step
                qd_target[j] = step / dt_s
    over = backstop_kernel(wrench_world, s, limit_n, dt_s)
    strap = s[S_STRAP]
    room = (limit_n - strap) / ((1.0 - GOVERNOR_SOFT) * limit_n)
    g = s[S_GOVERNOR]
    s[S_GOVERNOR] = max(0.0, g - dt_s / GOVERNOR_EASE_S, min(room, g + dt_s / GOVERNOR_RECOVER_S, 1.0))
    s[S_RELEASED] += dt_s
    share = s[S_GOVERNOR] * min(1.0, s[S_RELEASED] / SOFT_START_S)
    for j in range(n):
        q_des[j] = q[j] + share * (q_target[j] - q[j])
        qd_des[j] = qd[j] + share * (qd_target[j] - qd[j]) - (1.0 - share) * GOVERNOR_DAMPING * qd[j]
    return over


class _Follower:
    """The affected arm's state: its IK, work buffers, the last valid target and its rate."""

    def __init__(self, est):
        a = est.arm
        lim = np.array(a.joint_limits_rad)
        self.lo = np.ascontiguousarray(lim[:, 0] + TARGET_MARGIN_RAD)
        self.hi = np.ascontiguousarray(lim[:, 1] - TARGET_MARGIN_RAD)
        self.axes, self.points = jit.buffer(a.axes), jit.buffer(a.axis_points_m)
        self.pose, self.links, self.axes_w = np.zeros((4, 4)), np.zeros((7, 4, 4)), np.zeros((7, 3))
        self.target_points, self.q_new, self.result = np.zeros((3, 3)), np.zeros(7), np.zeros(2)
        self.q_mirror, self.qd_mirror = np.zeros(7), np.zeros(7)  # the last mirrored pose taken
        self.q_target, self.qd_target = est.q.copy(), np.zeros(7)
        self.s = np.zeros(N_STATE)
        self.s[S_GOVERNOR] = 1.0
        self.status = MI.TARGET_OK  # the last target's verdict (for the status and the tests)

    def restart(self, est) -> None:
        self.q_target[:] = est.q
        self.qd_target[:] = 0.0
        self.s[S_RELEASED] = self.s[S_VALID] = 0.0

    def braked_backstop(self, est, limit_n: float) -> bool:
        """The backstop while the switch is held and the brakes are on (the supervisor's preload
        after a press or a reset): a strap force past it for STRAP_FAULT_S faults before the
        brakes would release onto it. With the switch released the count starts afresh."""
        if not est.enable:
            self.s[S_OVER] = 0.0
            return False
        return backstop_kernel(est.wrench_world, self.s, limit_n, est.dt_s)

    @property
    def refused_ticks(self) -> int:
        return int(self.s[S_REFUSED])

    @property
    def strap_force_n(self) -> float:
        return float(self.s[S_STRAP])

    @property
    def governor(self) -> float:
        return float(self.s[S_GOVERNOR])

    @property
    def distance_m(self) -> float:
        return float(self.result[0])


# the leader's task law: eq. 4.6's sum at k_i 0.015, the law the mirror was built and measured with; read
# through the arm at k_i 0.04 the faster leader drove the follower's joint 2 past 2.5 rad/s on a
# cross-body reach (tests/server/test_bilateral.py; docs/mirror.md)
LEADER_TASK = {"statics": 0.0, "gain": 0.015}


class _State:
    def __init__(self, est, p: dict):
        self.affected = bool(est.affected)
        self.follower = _Follower(est) if self.affected else None
        self.leader = None
        if not self.affected and p["leader"] >= 0.5:
            task = self.leader_mode = get("task-admittance")  # looked up once, not every tick
            self.leader_params = task.check_params(dict(LEADER_TASK, **{k: p[k] for k in ("gravity_support",
                                                                                      "friction_comp")}))
            self.leader = task.init(est, self.leader_params, {})


def _init(est, p: dict, data: dict):
    return _State(est, p)


def _step(st: _State, est, p: dict, data: dict, cmd: ModeCommand):
    if not st.affected:
        if st.leader is not None:
            st.leader = st.leader_mode.step(st.leader, est, st.leader_params, {}, cmd)
        support(cmd, p)
        return st
    f, peer = st.follower, est.peer
    if est.brakes or not est.enable or est.pressed or peer is None:
        over = f.braked_backstop(est, p["strap_force_limit"])  # (False, the count zeroed, with the switch released)
        f.restart(est)
        cmd.hold_at(est.q, est.qd if est.enable and not est.brakes else ZERO_7)
    else:
        moving = peer.enable and not peer.brakes
        if moving:
            f.status = MI.mirror_target_kernel(
                peer.q, peer.frames.frames[peer.tool_index], peer.points, peer.shoulder_in_trunk_m,
                est.shoulder_in_trunk_m, f.axes, f.points, f.lo, f.hi, p["min_distance"], f.pose, f.links, f.axes_w,
                f.target_points, f.q_new, f.result)
        over = follow_kernel(f.status, moving, f.q_new, peer.q, peer.qd, est.wrench_world, est.q, est.qd, f.q_mirror,
                             f.qd_mirror, f.q_target, f.qd_target, f.s, p["max_speed"] * est.dt_s,
                             p["strap_force_limit"], est.dt_s, cmd.q_des, cmd.qd_des)
        cmd.has_q_des = cmd.has_qd_des = True
    if over:
        cmd.request_fault("strap_force", f"a strap of the {est.arm.side} arm reads {f.s[S_STRAP]:.0f} N for "
                          f"{STRAP_FAULT_S * 1e3:.0f} ms; allowed {p['strap_force_limit']:g} N (the pull eases "
                          f"from {GOVERNOR_SOFT * 100:.0f} %, the fault at {STRAP_FAULT_FACTOR * 100:.0f} %)")
    cmd.stiffness_scale = p["stiffness"]
    support(cmd, p)
    return st


register(Mode("mirror", "Mirror therapy (both arms)",
              "The patient moves the unaffected arm; the affected arm is moved to the mirrored pose (hand and elbow), "
              "gently, with a force limit at each of its straps; its own effort still moves it.",
              PARAMS, _init, _step, bilateral=True))


@jit.warms
def _warm() -> None:
    from controller.admittance.modes import warm_estimate

    est, peer = warm_estimate(), warm_estimate()
    est.peer, est.affected = peer, True
    peer.affected = False
    est.shoulder_in_trunk_m, peer.shoulder_in_trunk_m = MI.shoulder_in_trunk_m("right", 0.4), np.zeros(3)
    p = get("mirror").check_params({})
    _step(_init(est, p, {}), est, p, {}, ModeCommand())
