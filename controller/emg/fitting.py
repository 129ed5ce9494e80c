"""The per-patient fit of the muscle model, section 6.2.2, from a training recording.

Data (step 1): the training protocol's trials (``protocols/builtin/emg-training.toml``) at
``FIT_RATE_HZ``: joint angles, activations from the EMG (section 6.1.1, each channel normalised
by its MVC), and the joint torques the patient applied, from the four force sensors
(Gamma = sum_k J_k^T F_k, eq. 4.25-4.30). The patient's muscles also hold up the patient's own arm,
which the sensors do not see, so the torque the muscles must explain is
    tau_muscles = Gamma + Phi(q) theta + b,
with Phi the limb's gravity regressor (the first mass moments of the upper arm and of the forearm
with the hand, ``limb_gravity_regressor``) and b a constant per joint (the sensors' residual bias,
passive tissue). theta and b enter linearly, so each evaluation solves them by least squares
(variable projection): the optimiser searches only the muscles' parameters.

Model (steps 2-3): per muscle the Hill model's nine reduced parameters (eq. 6.13-6.14; v_max fixed
at 10 optimal lengths per second), the paths' lengths and moment arms, eq. 6.11; the cost is
sum_j W_j sum_t (tau_model - tau_muscles)^2 over joints 1-4 with W = ``JOINT_WEIGHTS``: 1 for
the shoulder's joints 1-2 and the elbow, 0 for joint 3, the humerus' axial rotation, which is the
rotator cuff's (none of the seven muscles; the mock's patients make 80 % of it with "other
muscles"), so that its torque does not pull the fit; its R^2 is still reported. Each parameter is
searched in a box around the DAS4 model's own values (``parameter_box``), mapped to [0, 1] (log
scale for the scale-like ones). A set that fails step 6's validity check costs ``INVALID_COST``.

Methods (``controller/emg/search.py``): ``lbfgs`` (the default: L-BFGS-B on the gradient by
finite differences, each probe recomputing only the muscle its parameter belongs to,
``Problem.value_and_gradient``), ``cma``, ``ga`` (the dissertation's), ``anneal``; the box
(``controller/emg/box.py``). Held-out validation (step 10):
the fit sees the first repetitions' trials and is scored on the last repetition's.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from controller import frames as F
from controller import model, validate
from controller.emg import activation as A
from controller.emg import hill, paths
from controller.emg.search import METHOD_RUNS
from controller.emg.box import (V_MAX_PER_S, das4_values, from_unit, full_params, parameter_box,  # noqa: F401
                                to_unit, validity_margins)
from controller.emg.predictor import N_MODEL_JOINTS, joint_torques
from controller.errors import InputError

FIT_RATE_HZ = 25.0  # the activations' 5 Hz envelope sampled at 2.5 times its Nyquist rate
FIT_BISECTIONS = 14  # L_CE to (bracket, about 1 cm) / 2^14, below 1 um: a force error below 0.3 N
METHODS = ("lbfgs", "cma", "ga", "anneal")
INVALID_COST_FACTOR = 10.0  # an invalid set costs this many times the cost of predicting zero torque
FD_STEP = 1e-4  # the gradient's finite-difference step in the unit box (the CE search's precision is 1e-6 of its bracket)
JOINT_WEIGHTS = np.array([1.0, 1.0, 0.0, 1.0])
DEFAULT_EVALUATIONS = {"lbfgs": 6000, "cma": 6000, "ga": 60000, "anneal": 60000}
GRAVITY_MPS2 = np.array([0.0, 0.0, -model.GRAVITY_MPS2])


@dataclass(frozen=True, eq=False)
class TrainingData:
    """A training recording at ``FIT_RATE_HZ``: only the samples with the pedal pressed, each
    trial a stretch (``restart`` marks its first sample)."""

    t_s: np.ndarray  # (N,)
    q_rad: np.ndarray  # (N, 7)
    activation: np.ndarray  # (N, M)
    envelope_v: np.ndarray  # (N, M): the EMG's envelopes before normalisation (section 6.1.1 steps 1-4)
    tau_sensor_nm: np.ndarray  # (N, 4): Gamma, joints 1-4
    gravity: np.ndarray  # (N, 4, 2): the limb's gravity regressor
    lengths_m: np.ndarray  # (N, M)
    moment_arms_m: np.ndarray  # (N, M, 4)
    trial: np.ndarray  # (N,) the trial's index
    repetition: np.ndarray  # (N,) its repetition (1, 2, ...)
    restart: np.ndarray  # (N,) bool
    dt_s: float
    mvc_v: np.ndarray  # the MVC each channel was normalised by
    limb_moments_kg_m: np.ndarray | None = None  # (2,) known (``limb_moments``) or None: fitted
    shape_a: float = 1.0  # the activations' nonlinear gain (section 6.1.1 step 6)

    def known_torques(self, rows) -> np.ndarray:
        """Gamma plus, where the limb's moments are known, the torque that holds the limb up."""
        tau = self.tau_sensor_nm[rows]
        if self.limb_moments_kg_m is not None:
            tau = tau + self.gravity[rows] @ self.limb_moments_kg_m
        return tau

    def design(self, rows) -> np.ndarray:
        """The linear terms' regressors: one constant per joint, and the limb's two moments when unknown."""
        return _linear_design(self.gravity[rows], with_gravity=self.limb_moments_kg_m is None)


def interaction_torques(arm: model.Arm, q_rad: np.ndarray, wrench_sensor: np.ndarray) -> np.ndarray:
    """Gamma (N, 7) = sum_k J_k^T F_k: the sensors' wrenches (N, 4, 6, in their own frames, about
    their origins) rotated into the world and through each sensor's Jacobian (eq. 4.25-4.30)."""
    _, frames, _, jac = F.batch(arm, q_rad)
    names = tuple(arm.frames0)
    idx = [names.index(n) for n in model.SENSOR_NAMES]
    rot = frames[:, idx, :3, :3]
    world = np.concatenate([np.einsum("nkij,nkj->nki", rot, wrench_sensor[..., :3]),
                            np.einsum("nkij,nkj->nki", rot, wrench_sensor[..., 3:])], axis=-1)
    return np.einsum("nkij,nki->nj", jac[:, idx], world)


def limb_gravity_regressor(arm: model.Arm, q_rad: np.ndarray) -> np.ndarray:
    """(N, 4, 2): the torques about joints 1-4 that hold up a unit first mass moment (1 kg m)
    along the upper arm (from the shoulder) and along the forearm (from the elbow). The forearm's
    and hand's mass at the elbow acts along the upper arm, so two moments describe the limb."""
    links, _, axes, _ = F.batch(arm, q_rad)
    elbow, wrist = links[:, 3, :3, 3], links[:, 4, :3, 3]
    d_upper = elbow / np.linalg.norm(elbow, axis=1, keepdims=True)
    d_fore = (wrist - elbow) / np.linalg.norm(wrist - elbow, axis=1, keepdims=True)
    out = np.zeros((len(q_rad), N_MODEL_JOINTS, 2))
    for j in range(N_MODEL_JOINTS):
        if j < 3:
            out[:, j, 0] = -np.einsum("ni,ni->n", axes[:, j], np.cross(d_upper, GRAVITY_MPS2))
        out[:, j, 1] = -np.einsum("ni,ni->n", axes[:, j], np.cross(d_fore, GRAVITY_MPS2))
    return out


def limb_moments(mass_kg: float, upper_arm_m: float, forearm_m: float) -> np.ndarray:
    """The limb's first mass moments (kg m) from Winter's anthropometry (Biomechanics and Motor
    Control of Human Movement, table 4.1): upper arm 2.8 % of the body's mass with its centre at
    43.6 % of its length, forearm 1.6 % at 43.0 %, hand 0.6 % about 5 cm beyond the wrist; the
    forearm and hand at the elbow count along the upper arm (``limb_gravity_regressor``)."""
    m_u, m_f, m_h = 0.028 * mass_kg, 0.016 * mass_kg, 0.006 * mass_kg
    return np.array([m_u * 0.436 * upper_arm_m + (m_f + m_h) * upper_arm_m,
                     m_f * 0.430 * forearm_m + m_h * (forearm_m + 0.05)])


def from_recording(rec, arm: model.Arm, mvc_v=None, shape_a: float = 1.0, notch_hz: float = A.NOTCH_HZ,
                   rate_hz: float = FIT_RATE_HZ, limb_moments_kg_m=None) -> TrainingData:
    """Training data from a session recording (``server.storage.reading.RecordingData``): every
    trial (the pedal pressed) resampled at ``rate_hz``. ``mvc_v``: each channel's MVC envelope
    (V); None takes the largest 0.5 s mean of the recording's own envelope (a stand-in when no
    maximal-effort recording exists: the fit's C1 absorbs the scale). ``limb_moments_kg_m``:
    the patient's limb (``limb_moments``); None fits them with the offsets."""
    if len(rec.ticks) == 0 or len(rec.emg) == 0:
        raise InputError("recording", "has no ticks or no EMG", "a training session recorded with EMG")
    t = rec.column("t_s")
    enable = rec.column("enable") > 0.5
    emg_rate = float(len(rec.emg)) / len(t) * (1.0 / float(np.median(np.diff(t))))
    env = A.envelope(rec.emg, emg_rate, notch_hz=notch_hz)
    mvc = A.mvc_from_effort(rec.emg, emg_rate, notch_hz=notch_hz) if mvc_v is None else \
        validate.vector(mvc_v, "mvc_v", rec.emg.shape[1])
    step = max(1, int(round(1.0 / (rate_hz * float(np.median(np.diff(t)))))))
    edges = np.diff(np.concatenate([[0], enable.astype(int), [0]]))
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    rows, trial, restart = [], [], []
    for k, (s, e) in enumerate(zip(starts, ends)):
        idx = np.arange(s, e, step)
        if len(idx) < 10:
            continue
        rows.append(idx)
        trial.append(np.full(len(idx), k))
        restart.append(np.arange(len(idx)) == 0)
    if not rows:
        raise InputError("recording", "has no trial (the pedal was never held for 0.2 s)", "a training session")
    idx = np.concatenate(rows)
    reps = _repetitions(rec, t[starts])
    q = rec.column("q_rad")[idx]
    emg_idx = np.minimum((idx * len(rec.emg)) // len(t), len(rec.emg) - 1)
    act = A.nonlinear_gain(np.clip(env[emg_idx] / mvc, 0.0, 1.0), shape_a)
    tau = interaction_torques(arm, q, rec.column("wrench")[idx].reshape(-1, 4, 6))[:, :N_MODEL_JOINTS]
    lengths, arms = paths.lengths_and_moment_arms(q)
    trial_arr = np.concatenate(trial)
    return TrainingData(t_s=t[idx], q_rad=q, activation=act, envelope_v=env[emg_idx], tau_sensor_nm=tau, gravity=limb_gravity_regressor(arm, q),
                        lengths_m=lengths, moment_arms_m=arms[:, :, :N_MODEL_JOINTS], trial=trial_arr,
                        repetition=np.array([reps[k] for k in trial_arr]), restart=np.concatenate(restart),
                        dt_s=step * float(np.median(np.diff(t))), mvc_v=np.asarray(mvc), shape_a=float(shape_a),
                        limb_moments_kg_m=None if limb_moments_kg_m is None else
                        np.array([validate.scalar(v, "limb_moments_kg_m", 0.0, 5.0, " kg m") for v in limb_moments_kg_m]))


def _repetitions(rec, press_times) -> list:
    """Each trial's repetition from the protocol's trial_start events (1 for all without them)."""
    starts = sorted((e for e in rec.events if e.get("kind") == "trial_start"), key=lambda e: e["t_s"])
    out = []
    for tp in press_times:
        ev = max((e for e in starts if e["t_s"] <= tp + 1e-9), key=lambda e: e["t_s"], default=None)
        out.append(int(ev.get("repetition", 1)) if ev else 1)
    return out


# ---------------------------------------------------------------- the cost
class Problem:
    """The fit's cost on a set of training rows, as a function of the unit-box vector."""

    def __init__(self, data: TrainingData, rows: np.ndarray, bisections: int = FIT_BISECTIONS):
        self.data, self.rows, self.bisections = data, np.asarray(rows, dtype=bool), bisections
        self.start, self.lo, self.hi = parameter_box()
        self.u0 = to_unit(self.start, self.lo, self.hi).ravel()
        self.dim = self.u0.size
        d = self.data
        self._len = np.ascontiguousarray(d.lengths_m[self.rows])
        self._act = np.ascontiguousarray(d.activation[self.rows])
        self._arms = d.moment_arms_m[self.rows]
        self._restart = np.asarray(d.restart[self.rows]) | _first_of_stretch(self.rows)
        self._tau = d.known_torques(self.rows)
        self._design = d.design(self.rows)
        # the linear terms' least squares, factored once: the design does not change between evaluations
        self._w = np.sqrt(JOINT_WEIGHTS)
        self._x = (self._design * self._w[None, :, None]).reshape(-1, self._design.shape[2])
        self._x_pinv = np.linalg.pinv(self._x)
        self.zero_cost = self.linear_cost(np.zeros_like(self._tau))
        self.evaluations = 0.0  # full-model evaluations (a gradient's one-muscle probes count as their share)
        self._lock = threading.Lock()
        m = self.start.shape[0]
        self._len_m = [np.ascontiguousarray(self._len[:, k:k + 1]) for k in range(m)]
        self._act_m = [np.ascontiguousarray(self._act[:, k:k + 1]) for k in range(m)]

    def params(self, u: np.ndarray) -> np.ndarray:
        return full_params(from_unit(np.asarray(u).reshape(self.start.shape), self.lo, self.hi))

    def model_torques(self, params: np.ndarray) -> np.ndarray:
        force, _ = hill.forces(params, self._len, self._act, self.data.dt_s, self.bisections, self._restart)
        return joint_torques(force, self._arms)

    def __call__(self, u) -> float:
        with self._lock:
            self.evaluations += 1
        p = self.params(u)
        if np.any(validity_margins(p[:, :9]) <= 0.0):
            return INVALID_COST_FACTOR * self.zero_cost
        cost = self.linear_cost(self.model_torques(p))
        return cost if math.isfinite(cost) else INVALID_COST_FACTOR * self.zero_cost

    def value_and_gradient(self, u, pool=None, step: float = FD_STEP) -> tuple[float, np.ndarray]:
        """The cost and its gradient in the unit box by forward differences (backward at the upper
        bound). A parameter moves one muscle's force only, so each probe recomputes that muscle
        alone (a seventh of an evaluation) and the others' torque is reused; a probe that leaves
        the valid region gives that coordinate no slope. Probes run on ``pool``."""
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        p = self.params(u)
        n_m = p.shape[0]
        with self._lock:
            self.evaluations += 1.0 + u.size / n_m
        if np.any(validity_margins(p[:, :9]) <= 0.0):
            return INVALID_COST_FACTOR * self.zero_cost, np.zeros(u.size)
        force, _ = hill.forces(p, self._len, self._act, self.data.dt_s, self.bisections, self._restart)
        tau = joint_torques(force, self._arms)
        cost = self.linear_cost(tau)
        if not math.isfinite(cost):
            return INVALID_COST_FACTOR * self.zero_cost, np.zeros(u.size)
        per = self.start.shape[1]

        def probe(k: int) -> float:
            m = k // per
            du = step if u[k] + step <= 1.0 else -step
            uk = u.copy()
            uk[k] += du
            pm = full_params(from_unit(uk.reshape(self.start.shape)[m:m + 1], self.lo[m:m + 1], self.hi[m:m + 1]))
            if validity_margins(pm[:, :9])[0] <= 0.0:
                return 0.0
            fm, _ = hill.forces(pm, self._len_m[m], self._act_m[m], self.data.dt_s, self.bisections, self._restart)
            t2 = tau + (fm[:, 0] - force[:, m])[:, None] * self._arms[:, m, :]
            c2 = self.linear_cost(t2)
            return (c2 - cost) / du if math.isfinite(c2) else 0.0

        grad = np.array(list(pool.map(probe, range(u.size))) if pool is not None else [probe(k) for k in range(u.size)])
        return cost, grad

    def linear_cost(self, tau_model: np.ndarray) -> float:
        """``_fit_linear``'s cost through the factored design (equal to 1e-9, tested)."""
        y = ((tau_model - self._tau) * self._w).reshape(-1)
        res = y - self._x @ (self._x_pinv @ y)
        return float(res @ res)


def _first_of_stretch(rows: np.ndarray) -> np.ndarray:
    """Samples that follow a skipped one: a stretch of the selection starts there."""
    idx = np.nonzero(rows)[0]
    return np.concatenate([[True], np.diff(idx) > 1])


def _linear_design(gravity: np.ndarray, with_gravity: bool = True) -> np.ndarray:
    """(N, 4, 4 or 6): one constant per joint, after the gravity regressor's two moments."""
    n = gravity.shape[0]
    offsets = np.broadcast_to(np.eye(N_MODEL_JOINTS), (n, N_MODEL_JOINTS, N_MODEL_JOINTS))
    return np.concatenate([gravity, offsets], axis=2) if with_gravity else np.array(offsets)


def _fit_linear(tau_model: np.ndarray, tau_sensor: np.ndarray, design: np.ndarray):
    """min over z of sum_j W_j |tau_model - tau_sensor - design z|_j^2: (cost, z)."""
    w = np.sqrt(JOINT_WEIGHTS)
    x = (design * w[None, :, None]).reshape(-1, design.shape[2])
    y = ((tau_model - tau_sensor) * w).reshape(-1)
    z, *_ = np.linalg.lstsq(x, y, rcond=None)
    res = y - x @ z
    return float(res @ res), z


def r2_per_joint(tau_model: np.ndarray, tau_sensor: np.ndarray, design: np.ndarray, z: np.ndarray) -> np.ndarray:
    """R^2 per joint of ``tau_model`` against the torque the muscles must explain, Gamma +
    design z (z from the training rows)."""
    target = tau_sensor + design @ z
    ss_res = np.sum((tau_model - target) ** 2, axis=0)
    ss_tot = np.sum((target - target.mean(axis=0)) ** 2, axis=0)
    return 1.0 - ss_res / ss_tot


# ---------------------------------------------------------------- the methods
@dataclass
class FitResult:
    method: str
    seed: int
    params: np.ndarray  # (M, 10)
    cost: float
    evaluations: int
    wall_s: float
    history: list = field(default_factory=list)  # (evaluations, best cost) as the fit goes
    linear: np.ndarray | None = None  # gravity moments (2, kg m) and joint offsets (4, N m)
    r2_train: np.ndarray | None = None
    r2_held_out: np.ndarray | None = None
    # R^2 of what the mode adds (the model less the limb's weight and the offsets) against the
    # sensors' torque Gamma alone, held out: the same residual over Gamma's variance, not the
    # whole torque's (in which the limb's weight dominates)
    r2_interaction_held_out: np.ndarray | None = None
    valid: bool = True
    # the held-out rows: time with the pedal held (s, the trials back to back), the torque the muscles must explain and the
    # model's (N m, joints 1-4), which the Fits page plots
    held_out: dict | None = None

    def summary(self) -> dict:
        return {"method": self.method, "seed": self.seed, "cost": self.cost, "evaluations": self.evaluations,
                "wall_s": round(self.wall_s, 2), "valid": self.valid,
                "r2_train": _rounded(self.r2_train), "r2_held_out": _rounded(self.r2_held_out),
                "r2_interaction_held_out": _rounded(self.r2_interaction_held_out),
                "gravity_moments_kg_m": _rounded(self.linear[:2]), "offsets_nm": _rounded(self.linear[2:]),
                "params": {g: dict(zip(hill.PARAMS + ("v_max_mps",), map(float, p)))
                           for g, p in zip(paths.MUSCLES, self.params)}}


def _rounded(a):
    return None if a is None else [round(float(v), 4) for v in a]


def split(data: TrainingData) -> tuple[np.ndarray, np.ndarray]:
    """Step 10: (training rows, held-out rows): the last repetition is held out."""
    last = int(data.repetition.max())
    if last < 2:
        raise InputError("recording", "has one repetition", "at least two (the last one is held out)")
    return data.repetition < last, data.repetition == last


def workers() -> int:
    """The threads a fit uses: the cores this process may run on (a clinic's server starts the fit
    off the loop's core; the Hill kernel releases the GIL, so a population runs in parallel)."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def fit(data: TrainingData, method: str = "lbfgs", seed: int = 0, max_evaluations: int | None = None,
        target_cost: float | None = None, progress=None, threads: int | None = None) -> FitResult:
    """Fit the seven muscles' parameters on the training rows (``split``) and score them on the
    held-out ones. ``progress(evaluations, best_cost)`` is called as the fit goes; ``target_cost``
    stops it once reached (to count the evaluations a method needs). The default's gradient
    probes and CMA-ES's generations run on ``threads`` (default ``workers()``); the GA and
    annealing are sequential by nature."""
    method = validate.choice(method, "method", METHODS)
    budget = DEFAULT_EVALUATIONS[method] if max_evaluations is None else \
        validate.integer(max_evaluations, "max_evaluations", 10, 10_000_000)
    seed = validate.integer(seed, "seed", 0, 2 ** 32 - 1)
    train, held = split(data)
    prob = Problem(data, train)
    t0 = time.perf_counter()
    best = {"u": prob.u0.copy(), "cost": prob(prob.u0)}
    history = [(int(round(prob.evaluations)), best["cost"])]

    def seen(u, cost):
        if cost < best["cost"]:
            best["u"], best["cost"] = np.array(u, dtype=float), float(cost)
        if prob.evaluations % 50 == 0 or cost <= best["cost"]:
            if not history or history[-1][1] != best["cost"] or prob.evaluations % 50 == 0:
                history.append((int(round(prob.evaluations)), best["cost"]))
                if progress is not None:
                    progress(int(round(prob.evaluations)), best["cost"])
        return target_cost is not None and best["cost"] <= target_cost

    METHOD_RUNS[method](prob, budget, seed, threads or workers(), seen, best["cost"])
    wall = time.perf_counter() - t0
    history.append((int(round(prob.evaluations)), best["cost"]))
    params = prob.params(best["u"])
    result = FitResult(method=method, seed=seed, params=params, cost=best["cost"], evaluations=int(round(prob.evaluations)),
                       wall_s=wall, history=history)
    score(result, data, train, held)
    return result


def score(result: FitResult, data: TrainingData, train: np.ndarray, held: np.ndarray) -> FitResult:
    """The linear terms from the training rows, R^2 per joint on both, validity by ``hill.valid``."""
    tau_train = Problem(data, train).model_torques(result.params)
    tau_held = Problem(data, held).model_torques(result.params)
    score_torques(result, data, train, held, tau_train, tau_held)
    result.valid = all(hill.valid(hill.HillParams(*p)) for p in result.params)
    return result


def score_torques(result, data, train, held, tau_train, tau_held):
    """``score`` for model torques given on the training and held-out rows (also the ceiling's)."""
    design_train, design_held = data.design(train), data.design(held)
    _, z = _fit_linear(tau_train, data.known_torques(train), design_train)
    known = data.limb_moments_kg_m is not None
    result.linear = np.concatenate([data.limb_moments_kg_m, z]) if known else z
    result.r2_train = r2_per_joint(tau_train, data.known_torques(train), design_train, z)
    result.r2_held_out = r2_per_joint(tau_held, data.known_torques(held), design_held, z)
    gamma = data.tau_sensor_nm[held]
    intent = tau_held - (data.known_torques(held) - gamma) - design_held @ z
    result.r2_interaction_held_out = 1.0 - np.sum((intent - gamma) ** 2, axis=0) / np.sum(
        (gamma - gamma.mean(axis=0)) ** 2, axis=0)
    result.held_out = {"t_s": np.arange(int(np.count_nonzero(held))) * data.dt_s, "measured_nm": data.known_torques(held) + design_held @ z,
                       "model_nm": tau_held, "trial": data.trial[held]}
    return result
