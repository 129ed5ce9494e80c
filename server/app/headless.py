"""Headless protocol sessions and reports (the CLI's ``protocol run`` and ``report``).

``run_protocol`` runs a whole protocol on the mock device on simulated time: it makes sure the
virtual patient has a record in the store, opens a session (and its recording), runs the
protocol, closes the session and returns the analysis of its recording, the same numbers the
report shows.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from controller import model, validate
from controller import modes as M
from controller.errors import ExoError, InputError
from protocols import metrics, report
from protocols.runner import ProtocolRunner
from protocols.spec import Protocol
from protocols.spec import load as load_protocol
from server.app.clinic import ClinicServer, ServerConfig
from server.sim import config as patient_config
from server.storage import reading


async def run_protocol(name: str, patient: str, seed: int, data_dir: str | Path, device: str = "mock",
                       repetitions: int | None = None, device_options: dict | None = None,
                       mode_params: dict | None = None) -> dict:
    """``name``: a protocol's name or file, or a ``protocols.spec.Protocol`` itself (an experiment's
    variant of one); ``repetitions``: fewer (or more) than the protocol's own (the experiments'
    short versions); ``device_options``: the mock's besides its patient (``model_error``);
    ``mode_params``: {mode: {name: value}} the trials run with, as a therapist sets them on the Mode
    page ("" for every mode of the protocol that has the parameter; ``mode_settings``)."""
    if device not in ("mock", "mock-bilateral"):
        raise InputError("--device", f"is {device!r}", "'mock' or 'mock-bilateral' (a headless run needs the simulated patient)")
    protocol = name if isinstance(name, Protocol) else load_protocol(name)
    if protocol.bilateral and device != "mock-bilateral":
        raise InputError("--device", f"is {device!r} but {protocol.name} moves both arms", "'mock-bilateral'")
    if repetitions is not None:
        protocol = dataclasses.replace(protocol, repetitions=validate.integer(repetitions, "repetitions", 1, 100))
    settings = mode_settings(protocol, mode_params)
    cfg = patient_config.load(patient)
    t0 = time.perf_counter()
    server = ClinicServer(ServerConfig(realtime=False, data_dir=Path(data_dir), device=device,
                                       device_options=dict(device_options or {}, patient=cfg.source)))
    await server.start()
    try:
        ids = {p.id for p in server.patients()}
        if cfg.id not in ids:
            server.add_patient(patient_id=cfg.id, side=cfg.side, height_m=cfg.height_m, mass_kg=cfg.mass_kg,
                               upper_arm_m=cfg.upper_arm_m, forearm_m=cfg.forearm_m,
                               device_height_m=cfg.device_height_m, notes=f"virtual patient {patient}")
        session_id = server.select_patient(cfg.id)
        server.mode_params.update(settings)
        path = server.recorder.path
        runner = ProtocolRunner(server, protocol, seed, cfg.device_height_m, cfg.side, auto_reset=True,
                                rest_q_rad=model.REST_Q_RAD if device == "mock" else None)
        result = await runner.run()
        server.end_session()
        failed = server.recording_error
    finally:
        await server.stop()
    if failed:  # the device was stopped; what was recorded is on disk, cut short
        raise ExoError(failed)
    analysis = metrics.analyse(reading.read(path))
    summary = report.summarise(analysis)
    summary["run"] = dict(result, wall_s=time.perf_counter() - t0, session_id=session_id, recording=str(path),
                          trial_results=runner.results, mode_params=settings)
    return summary


def mode_settings(protocol: Protocol, mode_params: dict | None) -> dict:
    """{mode: checked parameters} for the protocol's modes that ``mode_params`` sets ({mode or "":
    {name: value}}); a parameter no mode of the protocol has, or out of its range, is refused."""
    given = dict(mode_params or {})
    for mode in given:
        if mode and mode not in protocol.modes:
            raise InputError("--param", f"names the mode {mode!r}", f"one of {protocol.name}'s: {', '.join(protocol.modes)}")
    names = {mode: {p.name for p in M.get(mode).params} for mode in protocol.modes}
    unused = set(given.get("", {})) - set().union(*names.values())
    if unused:
        raise InputError("--param", f"sets {', '.join(sorted(unused))}, which no mode of {protocol.name} has",
                         "a parameter of " + ", ".join(protocol.modes))
    out = {}
    for mode in protocol.modes:
        values = {k: v for k, v in given.get("", {}).items() if k in names[mode]}
        values.update(given.get(mode, {}))
        if values:
            out[mode] = M.get(mode).check_params(values)
    return out


def write_report(session_id: int, out: str | Path, data_dir: str | Path) -> dict:
    """Analyse one stored session's recording and write its report (HTML, PDF, CSV)."""
    from server.storage.store import Store

    store = Store(Path(data_dir) / "clinic.db")
    try:
        s = store.session(int(session_id))
        analysis = metrics.analyse(reading.read(s["recording_path"]))
        result = report.write_session_report(analysis, out)
        store.add_report(s["patient_id"], s["id"], "session", result["html"], {"pdf": result["pdf"], "csv": result["csv"]})
    finally:
        store.close()
    return result


SWIVEL_EVERY_TICKS = 10  # calibration poses every 10 ms of the recording
MIN_SWIVEL_FLEXION_RAD = 0.35  # 20 deg of elbow flexion: a straighter arm's swivel is no habit


def fit_swivel(session_id: int, data_dir: str | Path, accept: bool = False) -> dict:
    """Calibrate a patient's swivel from one stored session (chapter 5, issue 15's per-patient
    predictor): the poses of its recording where the enable switch was held and the elbow bent,
    fitted by ``controller.swivel.fit_predictor`` in the arm's world frame (joint 1's axis the
    swivel's reference, up the vertical), stored as the patient's "mouth" fit with its score
    (``packed`` feeds the swivel-admittance mode), accepted if ``accept``."""
    from controller.model import arm
    from controller.swivel import fit_predictor
    from server.storage.store import Store

    store = Store(Path(data_dir) / "clinic.db")
    try:
        s = store.session(int(session_id))
        rec = reading.read(s["recording_path"])
        side = rec.arms[0] if rec.arms else s.get("side", "right")
        a = arm(side)
        q = rec.column("q_rad")
        use = (rec.column("enable") > 0.5) & (q[:, 3] >= MIN_SWIVEL_FLEXION_RAD)
        use[np.arange(len(use)) % SWIVEL_EVERY_TICKS != 0] = False
        if use.sum() < 20:
            raise InputError("session", f"{session_id} has {int(use.sum())} usable poses (enable held, elbow bent "
                             f">= {np.degrees(MIN_SWIVEL_FLEXION_RAD):.0f} deg)", "a session of recorded reaches")
        t0 = time.perf_counter()
        p = fit_predictor(a.shoulder_m, rec.column("elbow_m")[use], rec.column("wrist_m")[use], a.axes[0],
                          vertical=(0.0, 0.0, 1.0))
        took = time.perf_counter() - t0
        version = store.add_fit(s["patient_id"], "mouth", {"packed": p.packed().tolist(), "predictor": p.to_dict()},
                                float(p.score_rad), source_session=int(session_id))
        if accept:
            store.accept_fit(s["patient_id"], "mouth", version)
    finally:
        store.close()
    return {"patient_id": s["patient_id"], "session": int(session_id), "version": version, "accepted": accept,
            "kind": p.kind, "poses": p.poses, "score_deg": round(float(np.degrees(p.score_rad)), 2),
            "fit_s": round(took, 2)}


def write_progress(patient_id: str, out: str | Path, data_dir: str | Path) -> dict:
    from server.storage.store import Store

    store = Store(Path(data_dir) / "clinic.db")
    try:
        summaries = []
        for s in store.sessions(patient_id):
            if Path(s["recording_path"]).is_file():
                summaries.append(report.summarise(metrics.analyse(reading.read(s["recording_path"]))))
        result = report.write_progress_report(patient_id, summaries, out)
        store.add_report(patient_id, None, "progress", result["html"], {"pdf": result["pdf"], "sessions": len(summaries)})
    finally:
        store.close()
    return result


def write_report_in_child(data_dir: str | Path, out: str | Path, session_id: int | None = None,
                          patient_id: str | None = None, timeout_s: float = 600.0) -> dict:
    """``write_report`` (or, with ``patient_id``, ``write_progress``) in a child process running
    ``exo-clinic report``; returns the command's JSON. The UI calls this: the analysis and the
    plots hold the GIL for seconds, and beside the same-process simulation of
    ``serve --mock --sim-speed`` they were starved (measured on a 2-core VM: 6 s alone, 17 s beside
    a simulation at speed 1, over 120 s once on CI); in a process of their own they also leave
    the UI's event loop and, on hardware, its loop process alone. A failure raises ``ExoError``
    with the command's own error line."""
    args = ["report", "--out", str(out)] + (["--patient", str(patient_id)] if patient_id is not None
                                            else [str(int(session_id))])
    return _cli_in_child(data_dir, args, "the report", timeout_s)


def fit_swivel_in_child(data_dir: str | Path, session_id: int, timeout_s: float = 300.0) -> dict:
    """``fit_swivel`` in a child process (`exo-clinic fit swivel SESSION`), for the UI: reading
    the recording and the fit hold the GIL for seconds (see ``write_report_in_child``)."""
    return _cli_in_child(data_dir, ["fit", "swivel", str(int(session_id))], "the swivel calibration", timeout_s)


FIT_NICE = 10  # the fit's child yields the CPU to the server and the UI (never to the loop: not its CPU)


def fit_emg_in_child(data_dir: str | Path, session_id: int, evaluations: int, progress=None,
                     timeout_s: float = 900.0) -> dict:
    """``exo-clinic emg fit --session S --progress`` in a child process, for the Fits page:
    ``progress(evaluations, best_cost)`` for each line it prints as it goes; returns its JSON, or
    raises ``ExoError`` with its error line. The child runs where the server's threads may (on
    hardware, off the loop's CPU: a child inherits the affinity of the thread that starts it)."""
    cmd, env = _child_command(data_dir, ["emg", "fit", "--session", str(int(session_id)), "--evaluations",
                                         str(int(evaluations)), "--progress", "--nice", str(FIT_NICE)])
    last, timed_out = None, threading.Event()
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
        timer = threading.Timer(timeout_s, lambda: (timed_out.set(), proc.kill()))  # a silent hang ends too
        timer.start()
        try:
            for line in proc.stdout:
                try:
                    msg = json.loads(line)
                except ValueError:
                    continue
                if isinstance(msg, dict) and set(msg) == {"evaluations", "cost"}:
                    if progress is not None:
                        progress(int(msg["evaluations"]), float(msg["cost"]))
                elif isinstance(msg, dict):
                    last = msg
            proc.wait()
        finally:
            timer.cancel()
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if timed_out.is_set():
            raise ExoError(f"the EMG fit did not finish in {timeout_s:.0f} s (the training session is kept; "
                           f"try `exo-clinic emg fit --session {int(session_id)}` from a shell)")
        if proc.returncode != 0 or last is None:
            err.seek(0)
            lines = [ln for ln in err.read().strip().splitlines() if ln.strip()]
            raise ExoError(f"the EMG fit failed: {lines[-1] if lines else f'exit code {proc.returncode}'}")
    return last


def _child_command(data_dir: str | Path, args: list) -> tuple[list, dict]:
    """``exo-clinic --data DATA ARGS --json`` as a child's command line and environment (this
    checkout on its path, installed or not)."""
    cmd = [sys.executable, "-m", "server.app.cli", "--data", str(data_dir)] + list(args) + ["--json"]
    root = str(Path(__file__).resolve().parent.parent)
    return cmd, dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])))


def _cli_in_child(data_dir: str | Path, args: list, what: str, timeout_s: float) -> dict:
    """``exo-clinic --data DATA ARGS --json`` in a child process: its JSON, or ``ExoError`` with
    the command's own error line."""
    cmd, env = _child_command(data_dir, args)
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    except subprocess.TimeoutExpired:
        raise ExoError(f"{what} did not finish in {timeout_s:.0f} s (the recording is kept; "
                       f"try `exo-clinic {' '.join(args[:2])}` from a shell)") from None
    if r.returncode != 0:
        lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
        raise ExoError(f"{what} failed: {lines[-1] if lines else f'exit code {r.returncode}'}")
    return json.loads(r.stdout.strip().splitlines()[-1])
