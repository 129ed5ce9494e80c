"""The ``exo-clinic`` command line.

    exo-clinic serve [--mock] [--patient-sim NAME] [--data DIR] [--port 8080] [--no-ui]
    exo-clinic patient add|list|show ...
    exo-clinic recording info FILE | recover IN OUT
    exo-clinic model | urdf

Exit codes: 0 success; 1 runtime failure (device, store, recording); 2 bad usage or input
(argparse's convention); 3 refused for safety (a latched fault). ``--json`` prints data as one
JSON object on the last line.
"""

from __future__ import annotations

import argparse
import asyncio
import getpass
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from controller import model, validate
from controller.errors import ExoError, InputError

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_SAFETY = 0, 1, 2, 3
DEFAULT_DATA = os.environ.get("EXO_CLINIC_DATA", "var")


def _print(data, as_json: bool, text: str) -> None:
    print(json.dumps(data, default=str) if as_json else text)


# ---------------------------------------------------------------- model / urdf
def _cmd_fit_swivel(args) -> int:
    from server.app.headless import fit_swivel

    out = fit_swivel(args.session, args.data, accept=args.accept)
    _print(out, args.json, f"patient {out['patient_id']}: swivel fit version {out['version']} ({out['kind']}, "
           f"{out['poses']} poses, cross-validated error {out['score_deg']} deg)"
           + ("; accepted" if out["accepted"] else "; not accepted (exo-clinic fit swivel --accept)"))
    return EXIT_OK


def _cmd_model(args) -> int:
    a = model.arm(args.side)
    info = {"side": a.side, "upper_length_m": a.upper_length_m, "lower_length_m": a.lower_length_m,
            "axes": a.axes.round(6).tolist(), "joint_limits_deg": np.degrees(a.joint_limits_rad).round(3).tolist(),
            "link_mass_kg": a.link_mass_kg.tolist(),
            "frames_at_zero_m": {k: v[1][:3, 3].round(4).tolist() for k, v in a.frames0.items()}}
    lines = [f"EXO-UL7 {a.side} arm: U = {a.upper_length_m} m, L = {a.lower_length_m} m"]
    for k, (lo, hi) in enumerate(info["joint_limits_deg"], start=1):
        lines.append(f"  joint {k}: axis {info['axes'][k - 1]}, limits {lo:g} .. {hi:g} deg")
    _print(info, args.json, "\n".join(lines))
    return EXIT_OK


def _cmd_urdf(args) -> int:
    from controller.urdf import urdf_text

    text = urdf_text(model.arm(args.side))
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return EXIT_OK


# ---------------------------------------------------------------- patients
def _store(args):
    from server.storage.store import Store

    return Store(Path(args.data) / "clinic.db")


def _cmd_patient_add(args) -> int:
    store = _store(args)
    p = store.add_patient(args.id, args.side, args.height, args.mass, args.upper_arm, args.forearm,
                          args.device_height, args.notes or "")
    _print(p.__dict__, args.json, f"added patient {p.id} ({p.side} arm)")
    return EXIT_OK


def _cmd_patient_list(args) -> int:
    ps = [p.__dict__ for p in _store(args).patients()]
    text = "\n".join(f"{p['id']:16s} {p['side']:5s} height {p['height_m']:.2f} m, device height "
                     f"{p['device_height_m']:.2f} m" for p in ps) or "no patients"
    _print({"patients": ps}, args.json, text)
    return EXIT_OK


def _cmd_patient_show(args) -> int:
    store = _store(args)
    p = store.patient(args.id)
    data = {"patient": p.__dict__, "sessions": store.sessions(p.id), "fits": store.fits(p.id),
            "reports": store.reports(p.id)}
    text = "\n".join([f"{k}: {v}" for k, v in p.__dict__.items()] +
                     [f"sessions: {len(data['sessions'])}, fitted parameters: {len(data['fits'])}, "
                      f"reports: {len(data['reports'])}"])
    _print(data, args.json, text)
    return EXIT_OK


# ---------------------------------------------------------------- recordings
def _cmd_recording_info(args) -> int:
    from server.storage import reading

    info = reading.info(args.file)
    index = ", ".join(f"{i} = {name}" for i, name in info["mode_index"].items())
    text = (f"{info['path']}: {'complete' if info['complete'] else 'CUT SHORT (run: exo-clinic recording recover)'}, "
            f"{info['ticks']} ticks over {info['duration_s']:.3f} s, {info['events']} events, "
            f"{info['emg_samples']} EMG samples; modes {', '.join(info['modes']) or '-'}\n"
            f"  mode column: {index or '-'}" + (" (inferred: the file predates the recorded map)"
                                                if info["mode_index_inferred"] else "") + "\n"
            f"  arms: {', '.join(info['arms'])}; tick row: " +
            ", ".join(f"{name}[{width}]" if width > 1 else name for name, width in info["layout"]))
    _print(info, args.json, text)
    return EXIT_OK if info["complete"] else EXIT_FAILURE


def _cmd_recording_recover(args) -> int:
    from server.storage import reading

    out = reading.recover(args.input, args.output)
    _print(out, args.json, f"recovered {out['messages']} messages into {out['out']}")
    return EXIT_OK


# ---------------------------------------------------------------- protocols and reports
def _cmd_protocol_list(args) -> int:
    from protocols.spec import builtin, load

    items = [{"name": p.name, "title": p.title, "modes": list(p.modes), "repetitions": p.repetitions,
              "targets": [t.name for t in p.targets], "trials": p.trials()} for p in map(load, builtin())]
    _print({"protocols": items}, args.json, "\n".join(f"{i['name']:14s} {i['title']} ({i['trials']} trials)"
                                                      for i in items))
    return EXIT_OK


def parse_mode_params(items) -> dict:
    """``--param`` values, "[MODE.]NAME=VALUE", as {MODE or "": {NAME: VALUE}} (checked by the run)."""
    out: dict = {}
    for item in items or ():
        key, eq, value = item.partition("=")
        mode, _, name = key.rpartition(".")
        try:
            number = float(value)
        except ValueError:
            number = None
        if not eq or not name or number is None:
            raise InputError("--param", f"is {item!r}", "[MODE.]NAME=VALUE with a number, e.g. statics=0 or "
                             "task-admittance.gain=0.015")
        out.setdefault(mode, {})[name] = number
    return out


def _cmd_protocol_run(args) -> int:
    from server.app.headless import run_protocol

    summary = asyncio.run(run_protocol(args.name, args.patient, args.seed, args.data, args.device,
                                       mode_params=parse_mode_params(args.param)))
    lines = [f"{summary['protocol']} on {summary['session']['patient_id']}, seed {summary['seed']}: "
             f"{summary['trials']} trials in {summary['run']['wall_s']:.0f} s (session {summary['run']['session_id']})"]
    for mode, m in summary["modes"].items():
        t = m["metrics"].get("duration_s", {})
        f = m["metrics"].get("force_mean_n.all", {})
        lines.append(f"  {mode:18s} {m['complete']}/{m['trials']} complete; time {t.get('mean') or 0:.2f} "
                     f"+- {t.get('ci95') or 0:.2f} s; force {f.get('mean') or 0:.1f} +- {f.get('ci95') or 0:.1f} N")
    for mode in summary["unavailable_modes"]:
        lines.append(f"  {mode:18s} unavailable (see the note)")
    for issue in summary["issues"]:
        lines.append(f"  note: {issue}")
    print("\n".join(lines))
    if args.json:
        print(json.dumps(summary, default=str))
    return EXIT_OK


def _cmd_emg_fit(args) -> int:
    from server.app.emg_fit import fit_emg

    if args.nice:
        os.nice(validate.integer(args.nice, "--nice", 0, 19))  # this process only

    def progress(evaluations, cost):
        if args.progress:
            print(json.dumps({"evaluations": evaluations, "cost": cost}), flush=True)

    out = fit_emg(args.data, patient=args.patient, session_id=args.session, method=args.method, seed=args.seed,
                  max_evaluations=args.evaluations, device=args.device, progress=progress, accept=args.accept)
    r2 = ", ".join(f"{v:.3f}" for v in out["r2_held_out"])
    text = (f"patient {out['patient_id']}: EMG fit version {out['version']} ({out['method']}, seed {out['seed']}) from "
            f"session {out['session']}: {out['evaluations']} evaluations in {out['wall_s']:.1f} s; held-out R^2 "
            f"per joint 1-4: {r2}")
    if "ceiling" in out:
        text += "\n  the patient's own muscles from the same EMG (ceiling): " + ", ".join(
            f"{v:.3f}" for v in out["ceiling"]["r2_held_out"])
    text += "; accepted" if out["accepted"] else "; not accepted (exo-clinic emg fit ... --accept)"
    if not out["valid"]:
        text += "\n  warning: a muscle's parameters fail the validity check (section 6.2.2 step 6)"
    _print(out, args.json, text)
    return EXIT_OK


def _cmd_emg_check(args) -> int:
    from server.app.emg_fit import check_session

    checks = check_session(args.data, args.session)
    lines = [f"channel {c['channel']}: " + ("ok" if c["ok"] else ", ".join(c["problems"])) for c in checks]
    _print({"session": args.session, "channels": checks}, args.json, "\n".join(lines))
    return EXIT_OK if all(c["ok"] for c in checks) else EXIT_USAGE


def _cmd_report(args) -> int:
    from server.app.headless import write_progress, write_report

    if args.patient:
        out = write_progress(args.patient, args.out, args.data)
        _print({k: v for k, v in out.items() if k != "rows"}, args.json, f"wrote {out['html']}, {out['pdf']}, {out['csv']}")
    else:
        if args.session is None:
            raise InputError("SESSION", "is missing", "a session id, or --patient ID for a progress report")
        out = write_report(args.session, args.out, args.data)
        _print({k: v for k, v in out.items()}, args.json, f"wrote {out['html']}, {out['pdf']}, {out['csv']}")
    return EXIT_OK


# ---------------------------------------------------------------- serve
def _cmd_serve(args) -> int:
    from server.app.serve import cmd_serve

    return cmd_serve(args)


# ---------------------------------------------------------------- therapists
def _cmd_therapist_add(args) -> int:
    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\n")
    else:
        password = getpass.getpass("password (10 characters or more): ")
        if getpass.getpass("again: ") != password:
            raise InputError("password", "was not typed the same twice", "the same password twice")
    st = _store(args)
    try:
        st.add_therapist(args.username, password, args.role)
    finally:
        st.close()
    _print({"username": args.username, "role": args.role}, args.json, f"added {args.username} ({args.role})")
    return EXIT_OK


def _cmd_therapist_list(args) -> int:
    st = _store(args)
    try:
        names = st.therapists()
    finally:
        st.close()
    _print({"therapists": names}, args.json, "\n".join(names) or "no therapist accounts")
    return EXIT_OK


# ---------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="exo-clinic", description="EXO-UL7 clinic platform")
    p.add_argument("--data", default=DEFAULT_DATA, help=f"data folder: store and recordings (default {DEFAULT_DATA})")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("serve", help="start the clinic server (and its browser UI)")
    s.add_argument("--mock", action="store_true", help="run on the mock device (simulated EXO-UL7 and patient)")
    s.add_argument("--patient-sim", default="p01_mild", help="the mock's virtual patient (default p01_mild)")
    s.add_argument("--bilateral", action="store_true",
                   help="with --mock: both arms, for mirror therapy (docs/mirror.md)")
    s.add_argument("--device-config", help="CAN device configuration (TOML) for the real device")
    s.add_argument("--rate", type=float, default=1000.0, help="loop rate, Hz (default 1000)")
    s.add_argument("--host", default="127.0.0.1", help="UI address (default 127.0.0.1: this machine only)")
    s.add_argument("--port", type=int, default=8080, help="UI port (default 8080; a busy port is an error)")
    s.add_argument("--allow-origin", action="append", default=[], metavar="URL",
                   help="a web origin besides the server's own address whose pages may connect (for example "
                        "the clinic's host name behind a proxy: https://exo.clinic.example); repeatable")
    s.add_argument("--sim-speed", type=float, metavar="S",
                   help="mock only: run on simulated time at S x real time (0 = as fast as the CPU allows) in "
                        "this process instead of the 1 kHz real-time loop process. Without it or --realtime, "
                        "serve --mock chooses at start (fewer than 3 CPUs, or a warm-up that misses periods: "
                        "simulated time at x1)")
    s.add_argument("--realtime", action="store_true",
                   help="mock: run the 1 kHz real-time loop process even where the start-up check would choose "
                        "simulated time")
    s.add_argument("--gravity-fit", metavar="FILE",
                   help="the device's identified gravity model (identify-gravity --out) instead of table A.3's")
    s.add_argument("--no-ui", action="store_true", help="run without the browser UI")
    s.add_argument("--verbose", action="store_true", help="print the loop's state every second")
    s.set_defaults(func=_cmd_serve)

    th = sub.add_parser("therapist", help="therapist accounts (sign-in to the UI)").add_subparsers(dest="action",
                                                                                               required=True)
    ta = th.add_parser("add", help="add an account (the password is asked for, or read from stdin)")
    ta.add_argument("username")
    ta.add_argument("--role", choices=["therapist", "admin"], default="therapist")
    ta.add_argument("--password-stdin", action="store_true", help="read the password from the first line of stdin")
    ta.add_argument("--json", action="store_true")
    ta.set_defaults(func=_cmd_therapist_add)
    tl = th.add_parser("list", help="list accounts")
    tl.add_argument("--json", action="store_true")
    tl.set_defaults(func=_cmd_therapist_list)

    pat = sub.add_parser("patient", help="patients in the store").add_subparsers(dest="action", required=True)
    a = pat.add_parser("add", help="add a patient (pseudonymous id)")
    a.add_argument("id")
    a.add_argument("--side", required=True, choices=model.SIDES)
    a.add_argument("--height", type=float, required=True, help="body height, m")
    a.add_argument("--mass", type=float, required=True, help="body mass, kg")
    a.add_argument("--upper-arm", type=float, required=True, help="shoulder to elbow, m")
    a.add_argument("--forearm", type=float, required=True, help="elbow to wrist, m")
    a.add_argument("--device-height", type=float, required=True, help="shoulder height seated, m")
    a.add_argument("--notes")
    a.add_argument("--json", action="store_true")
    a.set_defaults(func=_cmd_patient_add)
    ls = pat.add_parser("list", help="list patients")
    ls.add_argument("--json", action="store_true")
    ls.set_defaults(func=_cmd_patient_list)
    sh = pat.add_parser("show", help="one patient with sessions, fits and reports")
    sh.add_argument("id")
    sh.add_argument("--json", action="store_true")
    sh.set_defaults(func=_cmd_patient_show)

    rec = sub.add_parser("recording", help="session recordings (MCAP)").add_subparsers(dest="action", required=True)
    i = rec.add_parser("info", help="summary of a recording (exit 1 if it was cut short)")
    i.add_argument("file")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=_cmd_recording_info)
    r = rec.add_parser("recover", help="rebuild a valid file from one cut short by a crash")
    r.add_argument("input")
    r.add_argument("output")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=_cmd_recording_recover)

    pr = sub.add_parser("protocol", help="therapy protocols").add_subparsers(dest="action", required=True)
    pl = pr.add_parser("list", help="the built-in protocols")
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(func=_cmd_protocol_list)
    run = pr.add_parser("run", help="run a whole protocol headless on the mock device (simulated time)")
    run.add_argument("name", help="a built-in protocol or a protocol TOML file")
    run.add_argument("--device", default="mock", choices=["mock", "mock-bilateral"])
    run.add_argument("--patient", default="p01_mild", help="the virtual patient (a shipped name or a TOML file)")
    run.add_argument("--seed", type=int, default=0, help="seed of the target order (recorded)")
    run.add_argument("--param", action="append", default=[], metavar="[MODE.]NAME=VALUE",
                     help="a mode parameter for the run, as the Mode page sets it (repeatable): NAME=VALUE sets it in "
                          "each of the protocol's modes that has it, MODE.NAME=VALUE in one")
    run.add_argument("--json", action="store_true")
    run.set_defaults(func=_cmd_protocol_run)
    rp = sub.add_parser("report", help="write a session report (HTML, PDF, CSV) or a patient's progress report")
    rp.add_argument("session", nargs="?", type=int, help="the session id")
    rp.add_argument("--patient", help="a progress report over this patient's sessions instead")
    rp.add_argument("--out", required=True, help="the HTML file to write (PDF and CSV beside it)")
    rp.add_argument("--json", action="store_true")
    rp.set_defaults(func=_cmd_report)

    ft = sub.add_parser("fit", help="fit a patient's parameters from a stored session").add_subparsers(
        dest="what", required=True)
    fs = ft.add_parser("swivel", help="calibrate the patient's swivel predictor from a session's reaches (chapter 5)")
    fs.add_argument("session", type=int, help="the session id")
    fs.add_argument("--accept", action="store_true", help="make it the fit the swivel-admittance mode uses")
    fs.add_argument("--json", action="store_true")
    fs.set_defaults(func=_cmd_fit_swivel)

    emg = sub.add_parser("emg", help="EMG: the per-patient muscle-model fit and the electrode check (chapter 6)")
    emg_sub = emg.add_subparsers(dest="action", required=True)
    ef = emg_sub.add_parser("fit", help="fit a patient's muscle model from a training session (section 6.2.2)")
    ef.add_argument("--device", default="mock", choices=["mock"], help="with --patient: record the training on the mock")
    ef.add_argument("--patient", help="a virtual patient: run the emg-training protocol on the mock, then fit")
    ef.add_argument("--session", type=int, help="fit from this stored training session instead")
    ef.add_argument("--method", default="lbfgs", choices=["lbfgs", "cma", "ga", "anneal"],
                    help="lbfgs (default: a gradient method), cma (CMA-ES), ga (the dissertation's), anneal (simulated annealing)")
    ef.add_argument("--seed", type=int, default=0)
    ef.add_argument("--evaluations", type=int, help="the cost evaluations allowed (default per method)")
    ef.add_argument("--progress", action="store_true", help="print the best cost as the fit goes (JSON lines)")
    ef.add_argument("--accept", action="store_true", help="make it the fit the emg-admittance mode uses")
    ef.add_argument("--nice", type=int, default=0, help="lower this fit's CPU priority by 0-19 (the UI's fits: 10)")
    ef.add_argument("--json", action="store_true")
    ef.set_defaults(func=_cmd_emg_fit)
    ec = emg_sub.add_parser("check", help="check a session's EMG channels (flat, saturated, mains hum, drift)")
    ec.add_argument("session", type=int, help="the session id")
    ec.add_argument("--json", action="store_true")
    ec.set_defaults(func=_cmd_emg_check)

    from server.app.cli_experiments import add_parsers  # (it imports this module's helpers)

    add_parsers(sub)

    m = sub.add_parser("model", help="print the device model of one arm")
    m.add_argument("--side", choices=model.SIDES, default="right")
    m.add_argument("--json", action="store_true")
    m.set_defaults(func=_cmd_model)
    u = sub.add_parser("urdf", help="export one arm as URDF")
    u.add_argument("--side", choices=model.SIDES, default="right")
    u.add_argument("--out", help="file to write (default: standard output)")
    u.set_defaults(func=_cmd_urdf)
    return p


def main(argv=None, ui_factory=None) -> int:
    """``ui_factory(args)``: checks the UI's options (a busy port is an error before the loop
    starts) and returns ``make(server)`` giving an object with ``async start()`` and ``stop()``."""
    args = build_parser().parse_args(argv)
    args.ui_factory = ui_factory
    try:
        return args.func(args)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except ExoError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_FAILURE
    except OSError as e:  # the machine's (a data folder that cannot be made, a full disk): said plainly
        print(f"error: {e.filename + ': ' if e.filename else ''}{e.strerror or e}", file=sys.stderr)
        return EXIT_FAILURE
    except Exception as e:  # a bug: one line for the user, the traceback kept for us
        import traceback

        where = Path(getattr(args, "data", DEFAULT_DATA)) / "logs" / time.strftime("crash-%Y%m%d-%H%M%S.txt")
        try:
            where.parent.mkdir(parents=True, exist_ok=True)
            where.write_text(traceback.format_exc(), encoding="utf-8")
            kept = f"the details are in {where}"
        except OSError:
            kept = "the details could not be written"
        print(f"error: an unexpected {type(e).__name__}: {e} ({kept}; please report it)", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
