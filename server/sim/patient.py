"""The virtual patient strapped into the mock device: an arm of its own, an intent, a nervous
system with delays and limited strength, and muscles that produce its shoulder and elbow torques.

- Arm: the device's axis directions with the patient's own segment lengths and a shoulder
  centre a few mm off the device's (misalignment). Anthropometric masses after Winter (upper
  arm 2.8 %, forearm 1.6 %, hand 0.6 % of body mass), isotropic inertias. The two virtual
  links of the shoulder (joints 1 and 2) get 0.011 kg m^2 each, centred on the shoulder (no
  gravity torque): with none, the null motion of joints 1 and 3 near their alignment has no
  inertia and the dynamics become too stiff to integrate.
- Intent: a script of moves. Each move goes to a posture by a minimum-jerk profile in joint
  space (Flash and Hogan's profile; planning in joint space keeps the path away from the
  IK's branch changes). A move to a tool pose takes the posture from the patient's own IK with
  its swivel habit (``server.sim.habit``: the mouth rule of eq. 5.22-5.24, a constant swivel,
  or the elbow as low as it goes, by patient), kept in the swivel interval its range of motion
  allows (section 5.4.1).
  The patient presses the enable switch (after its reaction time) before it moves and releases
  it after it is back at rest. Its pace follows its effort: where the force it feels at the straps
  exceeds a comfortable force the plan's clock slows (a device it must push harder gives a slower reach).
- Control (every 10 ms, for the moment one electromechanical delay ahead): inverse dynamics of
  its own arm along the plan, PD feedback on the state predicted one delay ahead, and a leaky
  integral of the tracking error (how it comes to carry a steady load such as the device's
  weight); torques limited by its strength. (Feeding the felt strap load back directly is
  positive feedback: the strap pushes back on every push of its own.) Delayed feedback alone
  cannot hold a light limb still (the wrist oscillates), so the muscles' intrinsic stiffness
  and damping about the commanded posture act without delay (``K_INTRINSIC``, applied as a
  joint torque, not through the Hill model).
  Shoulder and elbow torques go through static optimisation to the seven muscles' excitations;
  what they cannot make is left to "other muscles" (a residual without EMG, at most 20-30 % of
  a joint's capacity, 80 % for the humerus' axial rotation, the rotator cuff's); the wrist is
  driven directly. Near a target the patient corrects its aim from where it sees the device's
  peg (visual feedback through shoulder and elbow, 0.5 /s), as it must to get the peg into the hole.
  Its planned postures stay 10 degrees inside the device's joint limits (it has felt the stops).
- Muscles: activation follows excitation (first order); force follows activation one
  electromechanical delay later (``muscles.py``); EMG follows activation (``emg.py``).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin

from controller import kinematics as K
from controller import model
from controller.errors import ExoError
from controller.urdf import urdf_text
from server.sim.config import PatientConfig
from server.sim.habit import PLAN_MARGIN_RAD, SwivelHabit, reach_path, touch_posture
from controller.trial import Move  # noqa: F401  (re-exported: what a trial asks of the patient)
from controller.frames import ArmConsts
from controller.profile import duration_s, minimum_jerk
from server.sim.muscles import MuscleSet
from server.sim.dynamics import SCRATCH, dynamics_table
from server.sim.physics import PatientBody
from server.sim.patient_kernels import control_kernel, step_kernel

HEALTHY_MAX_TORQUE_NM = np.array([60.0, 60.0, 40.0, 60.0, 8.0, 10.0, 10.0])
REST_Q_RAD = model.REST_Q_RAD
CONTROL_PERIOD_S = 0.01
# Delayed voluntary feedback (on the state predicted one EMD ahead) ...
# (gains tuned so the patient neither oscillates at rest nor lags more than ~20 deg when it
# carries the device; higher delayed gains make a 5 Hz limit cycle)
KP = np.array([8.0, 8.0, 5.0, 5.0, 0.5, 0.5, 0.5])
KD = np.array([0.8, 0.8, 0.5, 0.4, 0.02, 0.02, 0.02])
# ... and the muscles' intrinsic impedance about the commanded posture, which acts at once.
K_INTRINSIC = np.array([25.0, 25.0, 12.5, 16.5, 1.5, 1.5, 1.5])
B_INTRINSIC = np.array([1.5, 1.5, 0.8, 1.0, 0.05, 0.05, 0.05])
PASSIVE_DAMPING = np.array([0.5, 0.5, 0.3, 0.3, 0.05, 0.05, 0.05])
# What the seven muscles cannot make, "other muscles" may, up to this fraction of each joint's
# capacity: most for joint 3 (axial rotation is the rotator cuff's, none of the seven).
RESIDUAL_FRACTION = np.array([0.3, 0.3, 0.8, 0.2])
VISUAL_GAIN_PER_S = 0.5  # how fast the patient corrects its aim from where it sees the peg
MAX_AIM_CORRECTION_RAD = 0.25
AIM_DAMPING_M = 0.05  # damped least-squares aim step: at most 1 / (2 * 0.05) = 10 rad per m of error
SETTLED_RADPS = 0.3
KI = np.array([40.0, 40.0, 27.0, 27.0, 3.0, 3.0, 3.0])
INTEGRAL_LEAK_PER_S = 0.05
SWIVEL_OFFSET_RAD = math.radians(4.0)
# A self-paced reach keeps every joint's peak speed below this (minimum jerk peaks at 1.875
# times the mean speed): the device's velocity limit is 2.5 rad/s and a patient lagging a heavy
# device catches up faster than it planned.
PEAK_JOINT_SPEED_RADPS = 2.0
GIVE_UP_AFTER_S = 0.3  # the device braked mid-trial for this long: the patient lets go
# Pace: a person moves as fast as a comfortable effort allows. Where the force it feels at the
# straps (the three straps' force, summed, low-passed over PACE_TAU_S) exceeds its
# ``comfortable_force_n``, its plan's clock slows in proportion (at twice that force, half
# speed), down to MIN_PACE. So a device that makes the patient push harder makes the reach slower,
# and one that helps it faster, up to its own plan. (0: the plan never waits, as before
# 2026-12-23: the reference runs.)
MIN_PACE = 0.25
PACE_TAU_S = 0.1


def human_arm(cfg: PatientConfig) -> model.Arm:
    """The patient's arm as an ``Arm`` (same axes as the device, its own lengths and masses)."""
    dev = model.arm(cfg.side)
    mirror = model.MIRROR if cfg.side == "left" else np.eye(3)
    offset = mirror @ np.array(cfg.misalignment_m)
    u, l = cfg.upper_arm_m, cfg.forearm_m
    shoulder = offset
    elbow = offset + (0, 0, -u)
    wrist = elbow + (0, 0, -l)
    m_ua, m_fa, m_h = 0.028 * cfg.mass_kg, 0.016 * cfg.mass_kg, 0.006 * cfg.mass_kg
    masses = (0.5, 0.5, m_ua, 0.6 * m_fa, 0.4 * m_fa, 0.01, m_h)
    com = np.array([shoulder, shoulder, shoulder + (0, 0, -0.436 * u), elbow + (0, 0, -0.3 * l),
                    elbow + (0, 0, -0.7 * l), wrist, wrist + (0, 0, -0.06)])
    points = np.array([shoulder] * 3 + [elbow] + [wrist] * 3)
    limits = np.degrees(dev.joint_limits_rad) + [-15, 15]
    return replace(dev, axis_points_m=_ro(points), shoulder_m=_ro(shoulder), elbow0_m=_ro(elbow), wrist0_m=_ro(wrist),
                   upper_length_m=u, lower_length_m=l, link_mass_kg=_ro(masses), link_com0_m=_ro(com),
                   joint_limits_rad=_ro(np.radians(limits)), frames0=dict(dev.frames0))


def _ro(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.flags.writeable = False
    return arr


@dataclass
class _Segment:
    t0: float
    duration: float
    start: np.ndarray
    end: np.ndarray
    tool_pose: np.ndarray | None = None  # the target the patient aims the peg at, if any
    dwell: float = 0.0
    aim: np.ndarray = None  # correction to ``end`` learned from seeing the peg
    started: bool = False  # ``start`` rebased to where the arm was when the move began
    path: object = None  # a hand-free reach's offsets from the joint-space line, by fraction (habit_path)

    def __post_init__(self):
        self.aim = np.zeros(7)


class VirtualPatient:
    """The patient's state, intent and nervous system. Owned by ``MockDevice``."""

    def __init__(self, cfg: PatientConfig, device_arm: model.Arm, rng: np.random.Generator):
        self.cfg = cfg
        self.rng = rng
        self.arm = self._attach(human_arm(cfg), device_arm)
        self.device_limits = np.array(device_arm.joint_limits_rad)
        self.model = pin.buildModelFromXML(urdf_text(self.arm, gyration_radius_m=(
            0.15, 0.15, 0.3 * cfg.upper_arm_m, 0.25 * cfg.forearm_m, 0.25 * cfg.forearm_m, 0.01, 0.04),
            name=f"patient_{cfg.id}", visuals=False, prefix="patient_"))
        self.model.gravity.linear = np.array([0.0, 0.0, -model.GRAVITY_MPS2])
        self.data = self.model.createData()
        self._consts = ArmConsts(self.arm)  # the arm's geometry and dynamics for the compiled control
        self._dyn = np.ascontiguousarray(dynamics_table(self.model, np.zeros(7)))
        self._gravity = np.array([0.0, 0.0, -model.GRAVITY_MPS2])
        self._gains = np.ascontiguousarray([KP, KD, KI, np.full(7, INTEGRAL_LEAK_PER_S)], dtype=np.float64)
        self._links, self._axes, self._scratch = np.zeros((7, 4, 4)), np.zeros((7, 3)), np.zeros((7, SCRATCH))
        self.muscles = MuscleSet(cfg, model.arm("right").axes)
        self.mouth_m = np.array(cfg.mouth_m) + self.arm.shoulder_m
        self.max_torque = HEALTHY_MAX_TORQUE_NM * np.array(cfg.strength)
        # Excitation ceiling per muscle: the weakest joint it crosses.
        crosses_elbow = np.abs(self.muscles.elbow_ab_m).sum(axis=1) > 0
        shoulder_strength = float(np.mean(cfg.strength[:3]))
        self.u_max = np.where(crosses_elbow, min(shoulder_strength, cfg.strength[3]), shoulder_strength)
        self.excitation = np.zeros(self.muscles.n)
        self.activation = np.zeros(self.muscles.n)
        delay_steps = max(1, int(round(cfg.emd_s / 0.001)))
        # the electromechanical delay as ring buffers: the oldest entry is the one due now
        self._act_delay = np.zeros((delay_steps, self.muscles.n))
        self._tau_delay = np.zeros((delay_steps, 7))
        self._delay_at = np.zeros(1, dtype=np.int64)
        self._tau_extra = np.zeros(7)  # residual + wrist torque (for t + delay)
        self.error_integral = np.zeros(7)
        self._eq_queue: deque = deque()  # (time, q, v): the commanded posture, for intrinsic impedance
        self._q_eq, self._v_eq = REST_Q_RAD.copy(), np.zeros(7)  # the posture the intrinsic impedance pulls to
        self.enable = False
        self.segments: list[_Segment] = []
        self.script_end_s = -1.0
        self.press_at_s = math.inf
        self.release_at_s = math.inf
        self.plan_delay_s = 0.0  # how far the plan's clock is behind the wall's (the pace, above)
        self.pace = 1.0
        self.felt_force_n = 0.0  # the straps' force now (the mock sets it each step when the pace is on)
        self._felt_lp_n = 0.0
        self.hold_q = REST_Q_RAD.copy()
        self.next_control_s = 0.0
        self.seen_tool_m: np.ndarray | None = None  # where the patient sees the device's peg
        self.unmet_torque_nm = np.zeros(7)
        sign = 1 if rng.random() > 0.5 else -1  # (drawn for every habit: the seeds' other draws stay as they were)
        self.swivel_rad = math.radians(cfg.swivel_deg) if cfg.swivel_habit == "constant" else \
            SWIVEL_OFFSET_RAD * sign + math.radians(cfg.swivel_deg)
        self.habit = SwivelHabit(cfg.swivel_habit, self.arm, self.device_limits, self.mouth_m, self.swivel_rad)

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _attach(h: model.Arm, dev: model.Arm) -> model.Arm:
        """Strap points on the patient's arm: where the device's cuffs and handle are at rest."""
        fk_dev = K.forward(dev, REST_Q_RAD)
        fk_h = K.forward(h, REST_Q_RAD)
        parents = {"upper_sensor": 3, "forearm_sensor": 5, "handle": 7, "handle_sensor": 7, "tip_sensor": 7, "tool": 7}
        frames = {}
        for name, parent in parents.items():
            link_rest, link_zero = fk_h.links[parent - 1], _link_zero(h, parent)
            local = np.linalg.inv(link_rest) @ fk_dev.frames[name]
            pose = link_zero @ local
            pose.flags.writeable = False
            frames[name] = (parent, pose)
        return replace(h, frames0=frames)

    # ------------------------------------------------------------------ intent
    @property
    def busy(self) -> bool:
        return bool(self.segments) or self.enable or math.isfinite(self.press_at_s)

    def perform(self, moves: list[Move], now_s: float, q_now: np.ndarray) -> float:
        """Start a trial: press enable after the reaction time, do ``moves``, release at rest.

        Returns the planned end time (s)."""
        t = now_s + self.cfg.reaction_s
        self.press_at_s = t
        self.plan_delay_s, self.pace = 0.0, 1.0
        t += 0.25  # from pressing the switch to starting to move
        self.segments = []
        q_from = np.array(q_now, dtype=float)
        poses = [np.asarray(mv.tool_pose, float) for mv in moves
                 if mv.tool_pose is not None and mv.swivel_rad is None and not mv.hand_free]
        common, margin = self.habit.trial_intervals(poses) if poses else (None, PLAN_MARGIN_RAD)
        lo, hi = self.device_limits[:, 0] + margin, self.device_limits[:, 1] - margin
        # one elbow posture for the whole trial where one serves all its poses (an insertion is not
        # made while the elbow swings), chosen at the first: the habit's, inside the trial's swivels
        phi = self.habit.choose(poses[0], q_from, common) if poses and common else None
        for mv in moves:
            tool_pose = None if mv.tool_pose is None else np.asarray(mv.tool_pose, float)
            if mv.hand_free and tool_pose is not None:  # the tip's place; the hand's orientation its own
                q_to = touch_posture(self.habit, tool_pose[:3, 3], REST_Q_RAD[4:7], q_from, tool_pose[:3, :3])
                q_to = self._ik(tool_pose, q_from) if q_to is None else q_to
                tool_pose = np.array(K.forward(self.arm, q_to).tool)
            else:
                q_to = REST_Q_RAD.copy() if tool_pose is None else self._ik(
                    tool_pose, q_from, phi if mv.swivel_rad is None else mv.swivel_rad)
            q_to = np.clip(q_to, lo, np.maximum(hi, lo))
            path, shortest = reach_path(self.habit, q_from, q_to, PEAK_JOINT_SPEED_RADPS * self.cfg.reach_speed) \
                if mv.hand_free else (None, 0.0)
            # a scripted duration is kept unless it would make a joint faster than the patient's peak
            dur = max(mv.duration_s, self._peak_limited(q_from, q_to)) if mv.duration_s else self._duration(q_from, q_to)
            dur = max(dur, shortest)
            self.segments.append(_Segment(t, dur, q_from, q_to, tool_pose, mv.dwell_s, path=path))
            q_from = q_to
            t += dur + mv.dwell_s
        self.release_at_s = t + 0.3
        self.script_end_s = self.release_at_s
        return self.release_at_s

    def _duration(self, a: np.ndarray, b: np.ndarray) -> float:
        """Self-paced duration: longer for larger joint excursions (shoulder and elbow)."""
        paced = (0.5 + 1.0 * float(np.linalg.norm(b[:4] - a[:4]))) / self.cfg.reach_speed
        return max(paced, self._peak_limited(a, b))

    def _peak_limited(self, a: np.ndarray, b: np.ndarray) -> float:
        """The shortest minimum-jerk duration that keeps every joint below the peak speed."""
        return duration_s(float(np.max(np.abs(b - a))), PEAK_JOINT_SPEED_RADPS * self.cfg.reach_speed)

    def give_up(self, t: float) -> None:
        """The device stopped (braked by a fault) while the patient held the switch: as instructed,
        it stops pushing, lets go of the switch after its reaction time and relaxes."""
        self.segments = []
        self.press_at_s = math.inf
        self.release_at_s = t - self.plan_delay_s + self.cfg.reaction_s  # on the plan's clock
        self.script_end_s = self.release_at_s
        self.error_integral[:] = 0.0

    def _ik(self, tool_pose: np.ndarray, fallback: np.ndarray, swivel_rad: float | None = None) -> np.ndarray:
        """The patient's own joint angles for a tool pose at ``swivel_rad`` (default: its habit's,
        inside this pose's allowed swivels, as far from the device's stops as the pose allows);
        ``fallback`` where the pose is out of its reach."""
        try:
            if swivel_rad is None:
                swivel_rad = self.habit.choose(tool_pose, fallback, self.habit.trial_intervals([tool_pose])[0])
            return K.inverse(self.arm, tool_pose, swivel_rad)
        except ExoError:
            return np.array(fallback, dtype=float)

    def _segment_at(self, t: float) -> _Segment:
        seg = self.segments[0]
        for s in self.segments:
            if t >= s.t0:
                seg = s
        return seg

    def _begin(self, seg: _Segment, q_now: np.ndarray) -> None:
        """A person starts a move from where the arm is, not from where it meant to be: when the
        device held the arm short of the last posture (a stop, a stiff strap), the plan of the
        next move starts at the arm, instead of springing from the unreached posture (which, with
        p03 at target 6, drove the device's joint 4 to 3 rad/s and a velocity fault)."""
        if not seg.started:
            seg.started = True
            seg.start = np.array(q_now, dtype=float) - self._previous_aim(seg)

    def _plan(self, t: float, seg: _Segment) -> np.ndarray:
        """The planned joint angles at time t in ``seg`` (a new array): the three samples of one
        control step share their segment, so a rebased start is no velocity spike."""
        x = minimum_jerk((t - seg.t0) / seg.duration)[0]
        prev = self._previous_aim(seg)
        if seg.tool_pose is not None and not seg.aim.any():
            seg.aim = prev.copy()  # what it learned aiming at the last target carries over
        q = seg.start + prev + (seg.end + seg.aim - seg.start - prev) * x
        return q if seg.path is None else q + seg.path(x)

    def _previous_aim(self, seg: _Segment) -> np.ndarray:
        i = self.segments.index(seg)
        return self.segments[i - 1].aim if i > 0 else np.zeros(7)

    def _correct_aim(self, t: float, q: np.ndarray, qd: np.ndarray) -> None:
        """Visual feedback: while dwelling at a target with the arm settled, nudge the aimed
        posture so the device's peg (which the patient sees) meets the target."""
        if self.seen_tool_m is None:
            return
        for seg in self.segments:
            # only once the planned move is over and the arm has (nearly) stopped: correcting
            # for the lag of a moving arm would overshoot
            if seg.tool_pose is not None and seg.t0 + seg.duration <= t <= seg.t0 + seg.duration + seg.dwell \
                    and float(np.max(np.abs(qd[:4]))) < SETTLED_RADPS:
                err = seg.tool_pose[:3, 3] - self.seen_tool_m
                jac = K.jacobian(self.arm, q, "tool")[:3, :4]  # aim with the shoulder and elbow
                # damped least squares: with the elbow near straight the Jacobian loses rank and a
                # plain least-squares step asked for a whole 0.25 rad of elbow in one 10 ms step
                dls = jac.T @ np.linalg.solve(jac @ jac.T + AIM_DAMPING_M ** 2 * np.eye(3), err)
                step = np.zeros(7)
                step[:4] = dls * (VISUAL_GAIN_PER_S * CONTROL_PERIOD_S)
                seg.aim = np.clip(seg.aim + step, -MAX_AIM_CORRECTION_RAD, MAX_AIM_CORRECTION_RAD)

    # ------------------------------------------------------------------ nervous system
    def control(self, t: float, q: np.ndarray, qd: np.ndarray) -> None:
        """Every 10 ms: decide excitations and torques for the moment t + EMD."""
        if t >= self.press_at_s:
            self.enable, self.press_at_s = True, math.inf
        tp = t - self.plan_delay_s  # the plan's clock
        if tp >= self.release_at_s:
            self.enable, self.release_at_s = False, math.inf
            self.segments = []
        if tp > self.script_end_s and self.segments:
            self.segments = []
        d, h = self.cfg.emd_s, CONTROL_PERIOD_S
        if self.segments:
            self._correct_aim(tp, q, qd)
            seg = self._segment_at(tp + d)
            q_ahead = q + qd * d
            self._begin(seg, q_ahead)
            # sampled at the plan's pace, so the planned velocity is the one the plan now moves at
            q0, q1, q2 = (self._plan(tp + d + k * h * self.pace, seg) for k in (-1, 0, 1))
            comfortable = self.cfg.comfortable_force_n
            if comfortable > 0:
                self._felt_lp_n += (self.felt_force_n - self._felt_lp_n) * min(1.0, h / PACE_TAU_S)
                self.pace = max(MIN_PACE, min(1.0, comfortable / max(self._felt_lp_n, 1e-9)))
                self.plan_delay_s += h * (1.0 - self.pace)
            self.hold_q = q1
        else:  # idle: the patient relaxes into the device and keeps its arm where it is
            self.hold_q = q.copy()
            self.error_integral *= 0.9
            q0 = q1 = q2 = self.hold_q.copy()
        v_plan, extra, unmet = np.empty(7), np.empty(7), np.empty(7)
        u = np.empty(self.muscles.n)
        m = self.muscles
        control_kernel(q0, q1, q2, q, qd, h, d, self._consts.axes, self._consts.points, self._dyn, self._gravity,
                       self._gains, self.max_torque, RESIDUAL_FRACTION, self.error_integral, m._geometry, m._mid,
                       m._work, self.u_max, self.excitation, self._links, self._axes, self._scratch, v_plan, u, extra,
                       unmet)
        self._eq_queue.append((t + d, q1.copy(), v_plan))
        self.excitation[:] = u  # in place: the mock's step kernel holds these buffers
        self._tau_extra[:] = extra
        self.unmet_torque_nm = unmet

    def prepare(self, t: float, q: np.ndarray, qd: np.ndarray) -> None:
        """What the nervous system decides at time t: the control step when it is due (every
        10 ms), and the commanded posture that reaches the muscles now (one EMD after it was sent)."""
        if t >= self.next_control_s:
            self.control(t, q, qd)
            self.next_control_s = t + CONTROL_PERIOD_S
        while self._eq_queue and self._eq_queue[0][0] <= t:
            _, q_eq, v_eq = self._eq_queue.popleft()
            self._q_eq[:], self._v_eq[:] = q_eq, v_eq

    def step_args(self, dt: float) -> tuple:
        """``step_kernel``'s arguments but the joint state and the output (the mock passes them to
        its own fused step)."""
        m = self.muscles
        return (self.excitation, self.activation, dt / self.cfg.activation_tau_s, self._act_delay, self._tau_delay,
                self._delay_at, self._tau_extra, self._q_eq, self._v_eq, K_INTRINSIC, B_INTRINSIC, m._geometry,
                m._mid, m._work)

    def step(self, t: float, dt: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Advance activation and delays by ``dt``; return the patient's active joint torques now."""
        self.prepare(t, q, qd)
        a = self.step_args(dt)
        out = np.empty(7)
        step_kernel(*a[:11], q, qd, *a[11:], out)
        return out

    def body(self, strap: dict) -> PatientBody:
        """The patient's arm for the physics: its joint damping and soft end-of-range stiffness."""
        return PatientBody(arm=self.arm, model=self.model, limits_rad=np.array(self.arm.joint_limits_rad),
                           damping_nms=PASSIVE_DAMPING, limit_stiffness_nm_per_rad=20.0, strap=strap)

    def ground_truth(self) -> dict:
        """The patient's parameters, for scoring fits against the truth."""
        return {
            "id": self.cfg.id, "side": self.cfg.side, "source": self.cfg.source,
            "mouth_m": self.mouth_m.tolist(), "swivel_habit": self.cfg.swivel_habit, "swivel_rad": self.swivel_rad,
            "emd_s": self.cfg.emd_s, "activation_tau_s": self.cfg.activation_tau_s,
            "upper_arm_m": self.cfg.upper_arm_m, "forearm_m": self.cfg.forearm_m,
            "misalignment_m": list(self.cfg.misalignment_m), "strength": list(self.cfg.strength),
            "muscles": [m.__dict__ for m in self.cfg.muscles],
            "muscle_model": "rigid-tendon Hill, shoulder moment arms linear in joints 1-3 (server/sim/muscles.py)",
        }


def _link_zero(a: model.Arm, parent: int) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = a.axis_points_m[parent - 1]
    return pose
