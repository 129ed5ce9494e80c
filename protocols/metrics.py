"""Outcome measures of chapters 4-6, computed the same way for every session, from the recording.

Per trial (enable switch press to release):
- force and torque per sensor, magnitude, mean and max (table 4.2); "all" is the sum of the
  upper arm, forearm and handle magnitudes (the aggregate of section 4.3.1);
- path length of the tip and the elbow, the sum of |dp| (table 4.3);
- completion time, press to release (table 4.4);
- interaction power per sensor P = f . v + tau . w, the sensors' velocities from the recorded
  joint angles through the forward kinematics and differentiation (section 6.2.4), and positive
  and negative energy kept apart (table 4.5);
- profiles over 0-100 % of task completion (figures 4.3-4.6), 101 points;
- kinematic measures beyond the dissertation: SPARC of the tip speed (Balasubramanian et al.
  2015), peak speed, number of speed peaks, path-length ratio (tip path over twice the farthest
  straight-line distance from the start: a reach and return), range of motion per joint.

Kinematics and power are evaluated at 100 Hz (every 10th tick, wrenches averaged over each
10-tick window): the motion's content is far below 50 Hz, and it keeps a session's analysis to
seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal

from controller import frames as F
from controller import model
from controller.model import SENSOR_NAMES
from protocols import mirror_metrics
from protocols.insertion import insertion

SENSOR_LABELS = {"upper_sensor": "Upper arm", "forearm_sensor": "Forearm", "handle_sensor": "Handle",
                 "tip_sensor": "Tip"}
DECIMATE = 10
PROFILE_POINTS = 101
STILL_MPS = 1e-3


# ---------------------------------------------------------------- smoothness
def sparc(speed: np.ndarray, fs: float, padlevel: int = 4, fc: float = 10.0, amp_th: float = 0.05) -> float:
    """Spectral arc length of a speed profile (Balasubramanian, Melendez-Calderon, Roby-Brami and
    Burdet 2015, J NeuroEng Rehabil 12:112), with their defaults: zero padding 4, cut-off 10 Hz,
    amplitude threshold 0.05. More negative is less smooth; a single minimum-jerk reach is
    about -1.6."""
    speed = np.asarray(speed, dtype=float)
    if speed.size < 4 or not np.any(speed):
        return float("nan")
    nfft = int(2 ** (math.ceil(math.log2(len(speed))) + padlevel))
    freq = np.arange(0, fs, fs / nfft)
    mag = np.abs(np.fft.fft(speed, nfft))
    mag = mag / mag.max()
    sel = freq <= fc
    f_sel, m_sel = freq[sel], mag[sel]
    above = np.nonzero(m_sel >= amp_th)[0]
    f_sel, m_sel = f_sel[above[0]:above[-1] + 1], m_sel[above[0]:above[-1] + 1]
    if len(f_sel) < 2:
        return 0.0
    return float(-np.sum(np.sqrt((np.diff(f_sel) / (f_sel[-1] - f_sel[0])) ** 2 + np.diff(m_sel) ** 2)))


# ---------------------------------------------------------------- one trial
@dataclass
class TrialMetrics:
    mode: str
    target: str
    repetition: int
    status: str  # complete, no_release, no_press, aborted
    t_press_s: float
    t_release_s: float | None
    duration_s: float | None
    force_mean_n: dict = field(default_factory=dict)
    force_max_n: dict = field(default_factory=dict)
    torque_mean_nm: dict = field(default_factory=dict)
    torque_max_nm: dict = field(default_factory=dict)
    path_tip_m: float = 0.0
    path_elbow_m: float = 0.0
    energy_pos_j: dict = field(default_factory=dict)
    energy_neg_j: dict = field(default_factory=dict)
    sparc: float = float("nan")
    peak_speed_mps: float = 0.0
    speed_peaks: int = 0
    path_ratio: float = float("nan")
    rom_deg: list = field(default_factory=list)
    profiles: dict = field(default_factory=dict)  # name -> list of PROFILE_POINTS values
    insertion: dict | None = None  # a peg trial's (protocols.insertion.Insertion.as_dict)
    bilateral: dict | None = None  # a two-arm trial's: the other arm's energy, the mirror tracking

    def scalars(self) -> dict:
        """The per-trial numbers, flat, for tables and statistics."""
        out = {"duration_s": self.duration_s, "path_tip_m": self.path_tip_m, "path_elbow_m": self.path_elbow_m,
               "energy_pos_j": self.energy_pos_j.get("total"), "energy_neg_j": self.energy_neg_j.get("total"),
               "energy_total_j": (self.energy_pos_j.get("total", 0.0) + self.energy_neg_j.get("total", 0.0)),
               "sparc": self.sparc, "peak_speed_mps": self.peak_speed_mps, "speed_peaks": float(self.speed_peaks),
               "path_ratio": self.path_ratio,
               "inserted": None if self.insertion is None else 100.0 * float(self.insertion["inserted"]),
               "t_insert_s": None if self.insertion is None else self.insertion["t_from_press_s"],
               "tip_force_insert_n": None if self.insertion is None else self.insertion["tip_force_n"]}
        b = self.bilateral or {}
        tr = b.get("tracking", {})
        out.update({"mirror_error_p95_cm": (tr.get("error_cm") or [None] * 3)[1],
                    "mirror_error_max_cm": (tr.get("error_cm") or [None] * 3)[2],
                    "mirror_swivel_max_deg": (tr.get("swivel_error_deg") or [None] * 2)[1],
                    "other_energy_pos_j": b.get("energy_pos_j"), "other_energy_neg_j": b.get("energy_neg_j")})
        for k in list(SENSOR_LABELS) + ["all"]:
            out[f"force_mean_n.{k}"] = self.force_mean_n.get(k)
            out[f"force_max_n.{k}"] = self.force_max_n.get(k)
            out[f"torque_mean_nm.{k}"] = self.torque_mean_nm.get(k)
            out[f"torque_max_nm.{k}"] = self.torque_max_nm.get(k)
        return out


def sensor_kinematics(arm: model.Arm, q: np.ndarray):
    """Positions (n, 4, 3) and rotations (n, 4, 3, 3) of the four sensors, tool and elbow (n, 3)
    (``controller.frames.batch``: every configuration in one compiled call)."""
    links, frames, _, _ = F.batch(arm, q)
    names = tuple(arm.frames0)
    idx = [names.index(n) for n in SENSOR_NAMES]
    sensors = frames[:, idx]
    pos, rot = sensors[:, :, :3, 3], sensors[:, :, :3, :3]
    return pos, rot, frames[:, names.index("tool"), :3, 3], links[:, 3, :3, 3]


def interaction_power(t: np.ndarray, pos: np.ndarray, rot: np.ndarray, wrench_sensor: np.ndarray) -> np.ndarray:
    """P (n, 4) = f . v + tau . w per sensor; wrenches in the sensor frames (n, 4, 6), velocities
    by differentiating the sensors' poses (central differences)."""
    vel = np.gradient(pos, t, axis=0)
    # angular velocity from the rotation's derivative: [w]x = dR/dt R^T
    drot = np.gradient(rot, t, axis=0)
    wx = drot @ np.swapaxes(rot, -1, -2)
    omega = 0.5 * np.stack([wx[..., 2, 1] - wx[..., 1, 2], wx[..., 0, 2] - wx[..., 2, 0], wx[..., 1, 0] - wx[..., 0, 1]], -1)
    f_world = np.einsum("nkij,nkj->nki", rot, wrench_sensor[..., :3])
    tau_world = np.einsum("nkij,nkj->nki", rot, wrench_sensor[..., 3:])
    return np.sum(f_world * vel, axis=-1) + np.sum(tau_world * omega, axis=-1)


def split_energy(t: np.ndarray, power_w: np.ndarray) -> tuple[float, float]:
    """Positive and negative interaction energy (J), kept apart (table 4.5): the trapezoidal
    integrals of max(P, 0) and min(P, 0)."""
    return (float(np.trapezoid(np.clip(power_w, 0, None), t)), float(np.trapezoid(np.clip(power_w, None, 0), t)))


def _profile(x: np.ndarray) -> list:
    s = np.linspace(0.0, 1.0, len(x))
    return np.interp(np.linspace(0.0, 1.0, PROFILE_POINTS), s, x).tolist()


def trial_metrics(arm: model.Arm, t: np.ndarray, q: np.ndarray, wrench_sensor: np.ndarray,
                  labels: dict | None = None) -> TrialMetrics:
    """Metrics of one trial from its tick arrays: times (n,), joint angles (n, 7) and the four
    wrenches in their sensor frames (n, 4, 6)."""
    labels = labels or {}
    m = TrialMetrics(mode=labels.get("mode", "?"), target=str(labels.get("target", "?")),
                     repetition=int(labels.get("repetition", -1)), status=labels.get("status", "complete"),
                     t_press_s=float(t[0]), t_release_s=labels.get("t_release_s"),
                     duration_s=labels.get("duration_s"))
    fmag = np.linalg.norm(wrench_sensor[..., :3], axis=-1)
    tmag = np.linalg.norm(wrench_sensor[..., 3:], axis=-1)
    for k, name in enumerate(SENSOR_LABELS):
        m.force_mean_n[name], m.force_max_n[name] = float(fmag[:, k].mean()), float(fmag[:, k].max())
        m.torque_mean_nm[name], m.torque_max_nm[name] = float(tmag[:, k].mean()), float(tmag[:, k].max())
        m.profiles[f"force.{name}"] = _profile(fmag[:, k])
        m.profiles[f"torque.{name}"] = _profile(tmag[:, k])
    allf, allt = fmag[:, :3].sum(axis=1), tmag[:, :3].sum(axis=1)
    m.force_mean_n["all"], m.force_max_n["all"] = float(allf.mean()), float(allf.max())
    m.torque_mean_nm["all"], m.torque_max_nm["all"] = float(allt.mean()), float(allt.max())
    m.profiles["force.all"], m.profiles["torque.all"] = _profile(allf), _profile(allt)
    # kinematics at 100 Hz
    idx = np.arange(0, len(t), DECIMATE)
    if len(idx) < 3:
        return m
    n = len(idx)
    w = wrench_sensor[: n * DECIMATE].reshape(n, DECIMATE, 4, 6).mean(axis=1) if len(t) >= n * DECIMATE \
        else wrench_sensor[idx]
    ts, qs = t[idx], q[idx]
    pos, rot, tool, elbow = sensor_kinematics(arm, qs)
    m.path_tip_m = float(np.sum(np.linalg.norm(np.diff(tool, axis=0), axis=1)))
    m.path_elbow_m = float(np.sum(np.linalg.norm(np.diff(elbow, axis=0), axis=1)))
    power = interaction_power(ts, pos, rot, w)
    for k, name in enumerate(SENSOR_LABELS):
        m.energy_pos_j[name], m.energy_neg_j[name] = split_energy(ts, power[:, k])
        m.profiles[f"power.{name}"] = _profile(power[:, k])
    total = power.sum(axis=1)
    m.energy_pos_j["total"], m.energy_neg_j["total"] = split_energy(ts, total)
    m.profiles["power.total"] = _profile(total)
    speed = np.linalg.norm(np.gradient(tool, ts, axis=0), axis=1)
    fs = 1.0 / float(np.median(np.diff(ts)))
    m.peak_speed_mps = float(speed.max())
    # a still arm has no movement to be smooth or not (below 1 mm/s is sensor and encoder noise)
    m.sparc = sparc(speed, fs) if m.peak_speed_mps >= STILL_MPS else float("nan")
    if speed.max() > 1e-6:
        peaks, _ = signal.find_peaks(speed, prominence=0.05 * speed.max())
        m.speed_peaks = int(len(peaks))
    reach = float(np.max(np.linalg.norm(tool - tool[0], axis=1)))
    m.path_ratio = m.path_tip_m / (2.0 * reach) if reach > 1e-3 else float("nan")
    m.rom_deg = np.degrees(qs.max(axis=0) - qs.min(axis=0)).tolist()
    m.profiles["speed.tip"] = _profile(speed)
    return m


# ---------------------------------------------------------------- a session
def session_clock(t_s: float) -> str:
    """Time since the session's start as a therapist reads it on a clock: ``m:ss`` (``h:mm:ss`` past an hour)."""
    t = max(0, int(round(t_s)))
    h, m, sec = t // 3600, t // 60 % 60, t % 60
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


@dataclass
class SessionAnalysis:
    session: dict
    trials: list  # of TrialMetrics
    issues: list  # human-readable data-quality findings
    unavailable_modes: list
    protocol: dict | None

    def modes(self) -> list[str]:
        seen = []
        for t in self.trials:
            if t.mode not in seen:
                seen.append(t.mode)
        return seen


def analyse(rec) -> SessionAnalysis:
    """Segment a recording (``server.storage.reading.RecordingData``) into trials and measure each."""
    session = _session_meta(rec)
    arm = model.arm(session.get("side", "right"))
    issues = []
    if not rec.complete:
        end = float(rec.column("t_s")[-1]) if len(rec.ticks) else 0.0
        issues.append(f"the recording was cut short (its last tick is at {end:.2f} s); trials after that are missing")
    if len(rec.ticks) == 0:
        issues.append("the tick stream is missing: no joint, force or switch data")
        return SessionAnalysis(session, [], issues, [], None)
    if len(rec.emg) == 0:
        issues.append("the EMG stream is missing or empty")
    seq = rec.column("seq")
    gaps = int(np.sum(np.diff(seq) > 1))
    if gaps:
        issues.append(f"{gaps} gaps in the device's sample sequence (samples the loop never saw)")
    if not rec.events:
        issues.append("the event stream is missing: trials are labelled by the enable switch alone")
    t = rec.column("t_s")
    session.setdefault("t0_s", float(t[0]))  # the session's clock: trials are labelled by time since its start
    sides = list(rec.tick_layout.sides)
    ia = sides.index(arm.side) if arm.side in sides else 0  # the treated arm's columns
    enable = rec.column("enable", ia) > 0.5
    q = rec.column("q_rad", ia)
    wrench = rec.column("wrench", ia).reshape(-1, 4, 6)
    tool = rec.column("tool_m", ia) if "tool_m" in rec.tick_layout.arm(ia) else None
    fault_bits = np.max([rec.column("faults", i) for i in range(len(sides))], axis=0)
    other = None
    if len(sides) > 1:  # a two-arm session: the other arm's work and the mirrored path, per trial
        io = 1 - ia
        other = (model.arm(sides[io]), rec.column("q_rad", io), rec.column("wrench", io).reshape(-1, 4, 6), sides[io])
    events = sorted(rec.events, key=lambda e: e.get("t_s", 0.0))
    starts = [e for e in events if e.get("kind") == "trial_start"]
    ends = [e for e in events if e.get("kind") == "trial_end"]
    returns = [e for e in events if e.get("kind") == "returned_to_rest"]
    mode_events = [e for e in events if e.get("kind") == "mode"]
    protocol = next((e for e in events if e.get("kind") == "protocol_start"), None)
    protocol_from = protocol["t_s"] if protocol else math.inf  # presses before or after it: free use, trials as ever
    protocol_to = next((e["t_s"] for e in events if e.get("kind") == "protocol_end"), math.inf) if protocol else -math.inf
    unavailable = [e["mode"] for e in events if e.get("kind") == "mode_unavailable"]
    for e in events:
        if e.get("kind") == "mode_unavailable":
            issues.append(f"{e['mode']} was not run: {e.get('reason', 'not built in this version')}")
    edges = np.diff(enable.astype(int))
    presses, releases = list(np.nonzero(edges == 1)[0] + 1), list(np.nonzero(edges == -1)[0] + 1)
    if enable[0]:
        presses.insert(0, 0)
    trials = []
    for p in presses:
        rel = next((r for r in releases if r > p), None)
        tp = float(t[p])
        start = max((e for e in starts if e["t_s"] <= tp + 1e-9), key=lambda e: e["t_s"], default=None)
        over = start and next((e["t_s"] for e in ends if e["t_s"] >= start["t_s"]), math.inf) < tp
        if protocol_from <= tp <= protocol_to and (start is None or over):  # between a protocol's trials: no trial
            rel_t = float(t[rel]) if rel is not None else math.inf
            if not any(tp <= e["t_s"] <= rel_t + 0.5 for e in returns):  # (the runner's return to rest: its own event)
                issues.append(f"a press at {session_clock(tp - t[0])} outside the protocol's trials: not counted as a trial")
            continue
        mode = start["mode"] if start else max((e for e in mode_events if e["t_s"] <= tp),
                                                key=lambda e: e["t_s"], default={"mode": "manual"})["mode"]
        labels = {"mode": mode, "target": start["target"] if start else "?",
                  "repetition": start["repetition"] if start else -1}
        end = rel if rel is not None else len(t)
        if rel is None:
            labels["status"] = "no_release"
            issues.append(f"trial at {session_clock(tp - t[0])} (target {labels['target']}, {mode}): the enable switch was never "
                          "released; its completion time is undefined and it is left out of the time statistics")
        else:
            labels.update(status="complete", t_release_s=float(t[rel]), duration_s=float(t[rel] - tp))
            faults = int(np.max(fault_bits[p:rel])) if rel > p else 0
            if faults:
                labels["status"] = "fault"
                issues.append(f"trial at {session_clock(tp - t[0])} (target {labels['target']}, {mode}): a safety fault stopped the "
                              "device during it; it is left out of the statistics")
        trials.append(trial_metrics(arm, t[p:end], q[p:end], wrench[p:end], labels))
        if other is not None and end > p:
            o = trial_metrics(other[0], t[p:end], other[1][p:end], other[2][p:end], labels)
            trials[-1].bilateral = {"other_side": other[3], "energy_pos_j": o.energy_pos_j.get("total"),
                                    "energy_neg_j": o.energy_neg_j.get("total"),
                                    "tracking": mirror_metrics.tracking(rec.ticks[p:end], rec.tick_layout.slices,
                                                                        arm.side, other[3])}
        if start and start.get("hole_center_m") is not None and tool is not None and end > p:
            ins = insertion(t[p:end], tool[p:end], start["hole_center_m"], start["hole_axis"],
                            np.linalg.norm(wrench[p:end, 3, :3], axis=1))
            trials[-1].insertion = ins.as_dict()
        if start:
            starts.remove(start)
    for e in events:
        if e.get("kind") == "trial_end" and e.get("status") == "no_press":
            issues.append(f"trial of target {e.get('target')} ({e.get('mode')}) at {e['t_s']:.2f} s: the enable "
                          "switch was never pressed")
    return SessionAnalysis(session, trials, issues, unavailable, protocol)


def _session_meta(rec) -> dict:
    import json

    meta = dict(rec.metadata.get("session", {}))
    for k, v in list(meta.items()):
        try:
            meta[k] = json.loads(v)
        except (TypeError, ValueError):
            pass
    return meta
