"""The per-patient EMG fit and the electrode check, headless (``exo-clinic emg fit|check``).

``fit_emg``: the training recording (a stored session, or on the mock a fresh run of the
``emg-training`` protocol), its channels checked (a bad one refuses the fit, named), the training
data with the patient's limb from the store's anthropometry, the fit (``controller.emg.fitting``),
stored with the patient as its "emg" fit (score: the mean held-out R^2 of joints 1, 2 and 4). On
the mock the recording carries the patient's truth, and the result says beside its own R^2 what
the patient's own muscles reach from the same EMG (the ceiling).
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np

from controller import model
from controller.emg import activation as A
from controller.emg import fitting
from controller.errors import InputError
from server.storage import reading

TRAINING_PROTOCOL = "emg-training"
SCORED_JOINTS = (0, 1, 3)  # the shoulder's joints 1-2 and the elbow (fitting.JOINT_WEIGHTS)


def check_recording(rec, names=None) -> list[dict]:
    """Section 6.1.1's electrode check on a recording's EMG (``activation.check_channels``)."""
    if len(rec.emg) == 0:
        raise InputError("recording", "has no EMG", "a session recorded with the EMG amplifier connected")
    # as before the mode starts (ClinicServer.check_emg): a muscle quiet through the recording is
    # mostly noise and hum on a good electrode, so a channel fails on hum that stands out of the others'
    return A.check_channels(rec.emg, emg_rate_hz(rec), names=names, resting=True)


def check_session(data_dir: str | Path, session_id: int) -> list[dict]:
    """``check_recording`` on a stored session's recording, the channels named by muscle."""
    from server.storage.store import Store

    store = Store(Path(data_dir) / "clinic.db")
    try:
        s = store.session(int(session_id))
    finally:
        store.close()
    rec = reading.read(s["recording_path"])
    return check_recording(rec, _names(rec))


def emg_rate_hz(rec) -> float:
    t = rec.column("t_s")
    return float(len(rec.emg)) / len(t) / float(np.median(np.diff(t)))


def _names(rec):
    from server.sim.config import MUSCLES

    return list(MUSCLES) if rec.emg.shape[1] == len(MUSCLES) else None


def _truth(rec):
    truth = rec.metadata.get("patient_truth")
    if not truth:
        return None
    return json.loads(truth["json"]) if isinstance(truth, dict) and "json" in truth else truth


def record_training(data_dir: str | Path, patient: str, seed: int = 0, device: str = "mock") -> int:
    """Run the training protocol on the mock for a virtual patient; returns its session id."""
    from server.app.headless import run_protocol

    summary = asyncio.run(run_protocol(TRAINING_PROTOCOL, patient, seed, data_dir, device))
    return int(summary["run"]["session_id"])


def training_data(data_dir: str | Path, session_id: int):
    """(training data, patient id, the mock's truth or None) from a stored session, its
    channels checked first (a bad one refuses, named) and the limb from the patient's record."""
    from server.storage.store import Store

    store = Store(Path(data_dir) / "clinic.db")
    try:
        s = store.session(int(session_id))
        p = store.patient(s["patient_id"])
    finally:
        store.close()
    rec = reading.read(s["recording_path"])
    bad = [c for c in check_recording(rec, _names(rec)) if not c["ok"]]
    if bad:
        raise InputError("EMG", "; ".join(f"channel {c['channel']}: {', '.join(c['problems'])}" for c in bad),
                         "every electrode passing the check (exo-clinic emg check)")
    arm = model.arm(rec.arms[0] if rec.arms else p.side)
    data = fitting.from_recording(rec, arm, limb_moments_kg_m=fitting.limb_moments(p.mass_kg, p.upper_arm_m,
                                                                                  p.forearm_m))
    return data, s["patient_id"], _truth(rec)


def fit_emg(data_dir: str | Path, patient: str | None = None, session_id: int | None = None, method: str = "lbfgs",
            seed: int = 0, max_evaluations: int | None = None, device: str = "mock", progress=None,
            accept: bool = False) -> dict:
    """Fit one patient's muscle model; returns the command's JSON (see the module docstring).
    ``accept``: make it the fit the emg-admittance mode uses (its ``packed`` vector)."""
    from controller.emg.mode import pack, trust
    from server.storage.store import Store

    if session_id is None:
        if patient is None:
            raise InputError("--patient", "is missing", "a virtual patient (with --device mock) or --session N")
        session_id = record_training(data_dir, patient, seed, device)
    data, patient_id, truth = training_data(data_dir, session_id)
    result = fitting.fit(data, method, seed, max_evaluations=max_evaluations, progress=progress)
    out = result.summary()
    score = float(np.mean([result.r2_held_out[j] for j in SCORED_JOINTS]))
    if truth is not None:
        out["ceiling"] = ceiling(data, truth)
    out.update(patient_id=patient_id, session=int(session_id), score=round(score, 4), samples=int(len(data.t_s)),
               mvc_v=[float(v) for v in data.mvc_v], accepted=bool(accept), held_out=held_out_curves(result))
    out["trust"] = [round(float(v), 4) for v in trust(result.r2_interaction_held_out)]
    packed = pack(result.params, data.mvc_v, data.shape_a, result.linear[:2], result.linear[2:], out["trust"]).tolist()
    store = Store(Path(data_dir) / "clinic.db")
    try:
        out["version"] = store.add_fit(patient_id, "emg", dict(out, packed=packed), score,
                                       source_session=int(session_id))
        if accept:
            store.accept_fit(patient_id, "emg", out["version"])
    finally:
        store.close()
    return out


def held_out_curves(result: fitting.FitResult, points: int = 400) -> dict:
    """The held-out repetition's torques on the scored joints (what the Fits page plots): at most
    ``points`` samples, in N m to 0.01."""
    h = result.held_out
    step = max(1, -(-len(h["t_s"]) // points))
    cols = list(SCORED_JOINTS)
    return {"joints": [j + 1 for j in cols], "t_s": np.round(h["t_s"][::step], 3).tolist(),
            "measured_nm": np.round(h["measured_nm"][::step][:, cols], 2).T.tolist(),
            "model_nm": np.round(h["model_nm"][::step][:, cols], 2).T.tolist()}


def ceiling(data: fitting.TrainingData, truth: dict) -> dict:
    """The mock patient's own muscles through the same data and scoring (``muscles.ceiling_torques``)."""
    from server.sim import config as patient_config
    from server.sim.muscles import ceiling_torques

    cfg = patient_config.load(truth["source"])
    train, held = fitting.split(data)
    qd = np.zeros_like(data.q_rad)
    for k in np.unique(data.trial):  # the joint speeds within each trial's stretch
        rows = data.trial == k
        qd[rows] = np.gradient(data.q_rad[rows], data.t_s[rows], axis=0)
    tau = ceiling_torques(cfg, data.q_rad, qd, data.envelope_v)
    r = fitting.FitResult("ceiling", 0, np.zeros((0, 10)), 0.0, 0, 0.0)
    fitting.score_torques(r, data, train, held, tau[train], tau[held])
    return {"r2_train": fitting._rounded(r.r2_train), "r2_held_out": fitting._rounded(r.r2_held_out),
            "r2_interaction_held_out": fitting._rounded(r.r2_interaction_held_out)}
