"""The therapy pages of the clinic UI: treatment mode, protocol, fits and reports (split from
``clinic_ui.app``; each builder takes the ``ClinicUI`` it serves, the client and its GUI)."""

from __future__ import annotations

import asyncio
import html
import time
from pathlib import Path

import numpy as np

from clinic_ui import forms, updater
from clinic_ui.access import Client
from controller.errors import InputError

REPORT_MIN_WIDTH_PX = 640  # a report narrower than this wraps its tables
CONTROL_PANEL_PX = 460  # viser's "large" control panel and its margin, left clear beside an open report


def validate_seed(value) -> int:
    return forms.parse_int(value, "seed", 0, 1_000_000)


def shown_param(p: dict) -> tuple[str, float, str]:
    """A mode parameter as a therapist reads it: (label, scale from the engineering value, unit)."""
    label = p.get("label") or p["name"]
    scale = float(p.get("display_scale") or 1.0)
    unit = p.get("display_unit") or p.get("unit") or ""
    return label, scale, f" {unit}" if unit else ""


# ---------------------------------------------------------------- treatment mode
def mode_page(ui, c: Client, g) -> None:
    modes = ui._call(ui.server.modes)
    by_name = {m["name"]: m for m in modes}
    pick = ui._ctl(c, g.add_dropdown("Treatment mode", tuple(by_name)))
    desc = g.add_markdown("")
    holder = {"inputs": {}, "folder": g.add_folder("Gains (within their safe bounds)")}
    apply = g.add_button("Apply mode")
    c.handles["mode_pick"] = pick

    def show(_=None):
        m = by_name[ui._choice(c, pick, "mode")]
        desc.content = f"**{html.escape(m['title'])}**: {html.escape(m['description'])}"
        for h, _p in holder["inputs"].values():
            h.remove()
            if h in c.controls:
                c.controls.remove(h)
        holder["inputs"] = {}
        with holder["folder"]:
            for p in m["params"]:
                label, scale, shown_unit = shown_param(p)
                unit = f" {p['unit']}" if p["unit"] else ""
                h = ui._ctl(c, g.add_text(
                    forms.range_label(label, round(p["lower"] * scale, 9), round(p["upper"] * scale, 9), shown_unit),
                    forms.show_number(p["default"] * scale),
                    hint=f"{p['description']}; engineering: {p['name']} = {p['lower']:g} .. {p['upper']:g}{unit}"))
                holder["inputs"][p["name"]] = (h, p)
        holder["folder"].visible = bool(m["params"])

    def do_apply(event):
        values = {}
        for name, (h, p) in holder["inputs"].items():
            label, scale, shown_unit = shown_param(p)
            values[name] = forms.parse_number(h.value, label, round(p["lower"] * scale, 9),
                                              round(p["upper"] * scale, 9), shown_unit) / scale
        checked = ui._call(ui.server.set_mode, ui._choice(c, pick, "mode"), **values)
        said = ", ".join(f"{shown_param(p)[0].lower()} {forms.show_number(checked[n] * shown_param(p)[1])}"
                         f"{shown_param(p)[2]}" for n, (h, p) in holder["inputs"].items())
        ui._say(c, f"mode {html.escape(pick.value)}" + (f": {html.escape(said)}" if said else ""))

    pick.on_update(ui._shown(c, show))
    show()
    ui._on(c, apply, "set_mode", do_apply)

# ---------------------------------------------------------------- protocols
def protocol_page(ui, c: Client, g) -> None:
    from protocols.spec import builtin, load

    names = builtin()
    pick = ui._ctl(c, g.add_dropdown("Protocol", tuple(names), initial_value="peg-in-hole-short" if
                                       "peg-in-hole-short" in names else names[0]))
    seed = ui._ctl(c, g.add_text("Seed [0 .. 1000000]", "0", hint="recorded; same seed, same order"))
    info = g.add_markdown("")
    start = g.add_button("Start protocol")
    pause = g.add_button("Pause")
    resume = g.add_button("Resume")
    abort = g.add_button("Abort", color="orange")
    c.handles["protocol_md"] = g.add_markdown("")
    c.handles["protocol_bar"] = g.add_progress_bar(0.0)

    def show(_=None):
        p = load(ui._choice(c, pick, "protocol"))
        info.content = (f"**{html.escape(p.title)}**: {p.trials()} trials; modes {', '.join(p.modes)}.\n\n"
                        + "\n".join(f"> {html.escape(i)}" for i in p.instructions))

    def do_start(event):
        from protocols.runner import ProtocolRunner

        if ui.runner is not None and ui.runner.active:
            raise InputError("protocol", f"{ui.runner.protocol.name} is {ui.runner.state}", "abort it first")
        srv = ui.server
        if srv.session_id is None:
            raise InputError("patient", "has no session", "start a session on the Patient page first")
        patient = ui._call(srv.store.patient, srv.patient_id)
        p = load(ui._choice(c, pick, "protocol"))
        if p.bilateral and len(srv.layout.sides) < 2:
            raise InputError("protocol", f"{p.name} moves both arms", "a two-arm device (exo-clinic serve --mock --bilateral)")
        seed_value = int(validate_seed(seed.value))
        ui.runner = ProtocolRunner(srv, p, seed_value, patient.device_height_m, patient.side)
        ui.show_targets(ui.runner.side, [t.pose(patient.device_height_m, ui.runner.side)[:3, 3] for t in p.targets])
        srv.protocol = ui.runner
        ui.run_future = asyncio.run_coroutine_threadsafe(ui.runner.run(), ui.loop)
        ui.run_future.add_done_callback(ui._protocol_done)
        ui._say(c, f"protocol {html.escape(p.name)} started (seed {seed_value})")

    pick.on_update(ui._shown(c, show))
    show()
    ui._on(c, start, "start_protocol", do_start)
    for button, action in ((pause, "pause"), (resume, "resume"), (abort, "abort")):
        ui._on(c, button, f"{action}_protocol", lambda e, a=action: ui.runner and
                 ui._call(getattr(ui.runner, a)))

# ---------------------------------------------------------------- fits
def fits_page(ui, c: Client, g) -> None:
    g.add_markdown("**Swivel (chapter 5)**: the elbow posture this patient takes along a reach, fitted from a "
                   "session of recorded reaches (the enable button held) and scored on reaches it was not "
                   "fitted on; an accepted fit guides the elbow in swivel-supported admittance.")
    calibrate = g.add_button("Calibrate the swivel from the last ended session")
    c.handles["fit_bar"] = bar = g.add_progress_bar(0.0, visible=False)
    c.handles["fit_result_md"] = result = g.add_markdown("")
    accept = g.add_button("Accept this swivel fit", visible=False)
    c.handles["fits_md"] = g.add_markdown("")
    refresh = g.add_button("List stored fits")
    last: dict = {}

    def patient_id():
        pid = ui.server.patient_id or (c.handles["patient_pick"].value if "patient_pick" in c.handles else None)
        if pid is None or pid not in ui._patient_ids():
            raise InputError("patient", "is not chosen", "a patient on the Patient page")
        return pid

    def do_calibrate(event):
        from server.app.headless import fit_swivel_in_child

        pid = patient_id()
        ended = [s for s in ui._call(ui.server.store.sessions, pid) if s.get("ended_s")]
        if not ended:
            raise InputError("session", f"none of {pid}'s sessions has ended", "a session of reaches, ended")
        sid = ended[-1]["id"]
        accept.visible = False
        bar.visible, bar.animated, bar.value = True, True, 30.0
        result.content = f"calibrating the swivel of {html.escape(pid)} from session {sid} ..."
        try:
            out = fit_swivel_in_child(ui.server.config.data_dir, sid)
        finally:
            bar.animated, bar.value = False, 100.0
        last.update(out)
        result.content = (f"**Swivel fit v{out['version']}** of {html.escape(pid)} from session {sid}: "
                          f"{html.escape(out['kind'])}, {out['poses']:,} poses, held-out error "
                          f"**{out['score_deg']} deg** (fitted in {out['fit_s']} s); not accepted yet.")
        accept.visible = True
        do_list(None)

    def do_accept(event):
        if not last:
            raise InputError("swivel fit", "is not calibrated yet", "calibrate first")
        ui._call(ui.server.store.accept_fit, last["patient_id"], "mouth", last["version"])
        accept.visible = False
        result.content += " **Accepted**: swivel-supported admittance uses it; the 3D view shows its prediction."
        updater.show_swivel_fit(ui, last["patient_id"])
        ui._say(c, f"swivel fit v{last['version']} of {html.escape(last['patient_id'])} accepted")
        do_list(None)

    def do_list(event):
        pid = patient_id()
        fits = ui._call(ui.server.store.fits, pid)
        c.handles["fits_md"].content = "\n".join(
            (f"- swivel v{f['version']}: held-out error {np.degrees(f['score']):.2f} deg" if f["kind"] == "mouth"
             else f"- EMG v{f['version']}: held-out R\u00b2 {f['score']:.2f} (mean of joints 1, 2, 4)" if f["kind"] == "emg"
             else f"- {f['kind']} v{f['version']}: score {f['score']:.4g}")
            + (" (accepted)" if f["accepted"] else "") for f in fits) or "no fits stored for this patient"

    ui._on(c, calibrate, "fit_swivel", do_calibrate)
    ui._on(c, accept, "accept_fit", do_accept)
    ui._on(c, refresh, "list_fits", do_list, view_only=True)
    emg_fits(ui, c, g, patient_id, lambda: do_list(None))


EMG_TRAINING = "emg-training"
EMG_PLOT_COLOURS = ("#1f77b4", "#2ca02c", "#d62728")  # joints 1, 2, 4: measured solid, model dashed
PROGRESS_EVERY_S = 0.2  # the cost plot's update rate while a fit runs


def emg_fits(ui, c: Client, g, patient_id, listed) -> None:
    """The EMG model's fit (section 6.2.2) on the Fits page: from the patient's last ended session
    of the EMG training protocol, in a child process (``fit_emg_in_child``) with a progress bar
    and the best cost as it goes; then the held-out repetition's torque, measured against the
    model's, and the therapist accepts or rejects the fit."""
    from controller.emg.fitting import DEFAULT_EVALUATIONS

    g.add_markdown("**EMG model (chapter 6)**: the seven muscles' parameters for this patient, fitted from an "
                   "ended session of the *EMG training* protocol (Protocol page) and scored on its last "
                   "repetition, which the fit does not see; an accepted fit drives EMG + admittance.")
    c.handles["emg_evals"] = evals = g.add_text("EMG fit evaluations", str(DEFAULT_EVALUATIONS["lbfgs"]))
    run = g.add_button("Fit the EMG model from the last training session")
    c.handles["emg_bar"] = bar = g.add_progress_bar(0.0, visible=False)
    c.handles["emg_cost"] = cost = g.add_uplot(
        data=(np.array([0.0, 1.0]), np.array([1.0, 1.0])), series=({"label": "evaluations"},
                                                                 {"label": "best cost", "stroke": "#c0392b", "width": 2}),
        title="EMG fit: best cost", scales={"x": {"time": False}, "y": {"distr": 3}}, aspect=2.0, visible=False)
    c.handles["emg_result_md"] = result = g.add_markdown("")
    series = [{"label": "time with the pedal held (s)"}]
    for joint, colour in zip((1, 2, 4), EMG_PLOT_COLOURS):
        series += [{"label": f"joint {joint} measured (N m)", "stroke": colour, "width": 2},
                   {"label": f"joint {joint} model (N m)", "stroke": colour, "width": 1, "dash": [6, 4]}]
    c.handles["emg_held_out"] = held = g.add_uplot(
        data=tuple(np.zeros(2) for _ in series), series=tuple(series), title="held-out repetition: joint torque",
        scales={"x": {"time": False}}, aspect=1.5, visible=False)
    accept = g.add_button("Accept this EMG fit", visible=False)
    reject = g.add_button("Reject this EMG fit", color="orange", visible=False)
    last: dict = {}

    def training_session(pid: str) -> int:
        ended = [s for s in ui._call(ui.server.store.sessions, pid)
                 if s.get("ended_s") and EMG_TRAINING in (s.get("summary") or {}).get("protocols", [])]
        if not ended:
            raise InputError("training session", f"{pid} has no ended session of the {EMG_TRAINING} protocol",
                             "run EMG training on the Protocol page, then end the session")
        return int(ended[-1]["id"])

    def do_fit(event):
        from server.app.headless import fit_emg_in_child

        budget = forms.parse_int(evals.value, "EMG fit evaluations", 100, 60_000)
        pid = patient_id()
        sid = training_session(pid)
        accept.visible = reject.visible = held.visible = False
        last.clear()
        bar.visible, bar.animated, bar.value = True, True, 0.0
        cost.visible = True
        xs, ys, shown = [], [], [0.0]
        result.content = f"fitting the EMG model of {html.escape(pid)} from session {sid} ..."

        def progress(n, best):
            xs.append(float(n))
            ys.append(float(best))
            now = time.monotonic()
            if now - shown[0] >= PROGRESS_EVERY_S:
                shown[0] = now
                bar.value = min(100.0, 100.0 * n / budget)
                cost.data = (np.array(xs), np.array(ys))

        try:
            out = fit_emg_in_child(ui.server.config.data_dir, sid, budget, progress)
        finally:
            bar.animated = False
        bar.value = 100.0
        if xs:
            cost.data = (np.array(xs), np.array(ys))
        last.update(out)
        r2 = out["r2_held_out"]
        text = (f"**EMG fit v{out['version']}** of {html.escape(pid)} from session {sid}: {out['evaluations']:,} "
                f"evaluations in {out['wall_s']:.0f} s; held-out R\u00b2 joint 1 **{r2[0]:.2f}**, joint 2 "
                f"**{r2[1]:.2f}**, joint 4 **{r2[3]:.2f}**")
        if out.get("ceiling"):
            ceil = out["ceiling"]["r2_held_out"]
            text += f" (the virtual patient's own muscles: {ceil[0]:.2f}, {ceil[1]:.2f}, {ceil[3]:.2f})"
        if not out.get("valid", True):
            text += ". **Warning**: a muscle's parameters fail the validity check (section 6.2.2 step 6)"
        result.content = text + "; not accepted yet."
        h = out["held_out"]
        cols = [np.array(h["t_s"])]
        for measured, modelled in zip(h["measured_nm"], h["model_nm"]):
            cols += [np.array(measured), np.array(modelled)]
        held.data = tuple(cols)
        held.visible = accept.visible = reject.visible = True
        listed()

    def do_accept(event):
        if not last:
            raise InputError("EMG fit", "is not fitted yet", "fit first")
        ui._call(ui.server.store.accept_fit, last["patient_id"], "emg", last["version"])
        accept.visible = reject.visible = False
        result.content += " **Accepted**: EMG + admittance uses it."
        ui._say(c, f"EMG fit v{last['version']} of {html.escape(last['patient_id'])} accepted")
        listed()

    def do_reject(event):
        if not last:
            raise InputError("EMG fit", "is not fitted yet", "fit first")
        accept.visible = reject.visible = False
        kept = ui._call(ui.server.store.accepted_fit, last["patient_id"], "emg")
        result.content += (" **Rejected** (kept in the store, not used): EMG + admittance "
                           + (f"keeps fit v{kept['version']}." if kept else "stays unavailable until a fit is accepted."))
        ui._say(c, f"EMG fit v{last['version']} of {html.escape(last['patient_id'])} rejected")
        last.clear()

    ui._on(c, run, "fit_emg", do_fit)
    ui._on(c, accept, "accept_emg_fit", do_accept)
    ui._on(c, reject, "reject_emg_fit", do_reject)

# ---------------------------------------------------------------- reports
def reports_page(ui, c: Client, g) -> None:
    make = g.add_button("End the session and write its report")
    make_confirm = g.add_button("Yes, end the session and write its report", color="orange", visible=False)
    progress = g.add_button("Progress report across this patient's sessions")
    listing = g.add_dropdown("Stored reports", ("(none)",))
    show = g.add_button("Open report")
    c.handles["report_where"] = g.add_markdown("")  # where the open report is (its own panel)
    paths: dict = {}

    def refresh():
        pid = ui.server.patient_id or (c.handles["patient_pick"].value if "patient_pick" in c.handles else None)
        reps = ui._call(ui.server.store.reports, pid) if pid else []
        paths.clear()
        for r in reps:
            paths[f"#{r['id']} {r['kind']} (session {r['session_id']})"] = r["path"]
        listing.options = tuple(paths) or ("(none)",)
        if paths:
            listing.value = list(paths)[-1]

    def do_make(event):
        sid = ui.server.session_id
        if sid is None:
            raise InputError("session", "is not open", "start a session and run a protocol first")
        ui._call(ui.server.protocol_blocks, "ending the session")
        make_confirm.visible = True
        ui._say(c, f"end session {sid} of patient {html.escape(str(ui.server.patient_id))} and write its "
                     "report? Confirm below.")

    def do_make_confirmed(event):
        from server.app.headless import write_report_in_child

        make_confirm.visible = False
        sid = ui.server.session_id
        if sid is None:
            raise InputError("session", "is not open", "start a session and run a protocol first")
        ui._call(ui.server.protocol_blocks, "ending the session")
        ui._call(ui.server.end_session)
        out = ui.reports_dir / f"session-{sid}.html"
        ui._say(c, f"writing the report of session {sid} ...")
        write_report_in_child(ui.server.config.data_dir, out, session_id=sid)
        refresh()
        open_report(None)
        ui._say(c, f"report of session {sid} written (HTML, PDF, CSV in {html.escape(str(out.parent))})")

    def do_progress(event):
        from server.app.headless import write_report_in_child

        pid = ui.server.patient_id or c.handles["patient_pick"].value
        out = ui.reports_dir / f"progress-{pid}.html"
        ui._say(c, f"writing the progress report of {html.escape(str(pid))} ...")
        write_report_in_child(ui.server.config.data_dir, out, patient_id=pid)
        refresh()
        open_report(None)

    def open_report(event):
        refresh() if event is not None and not paths else None
        path = paths.get(listing.value)
        if not path:
            raise InputError("report", "is not chosen", "a stored report from the list")
        text = Path(path).read_text(encoding="utf-8")
        body = text[text.index("<body>") + 6:text.rindex("</body>")] if "<body>" in text else text
        style = text[text.index("<style>"):text.index("</style>") + 8] if "<style>" in text else ""
        # the report's page styles, scoped to the report so they do not restyle the UI
        style = style.replace("body{", ".exo-report{").replace("}h1{", "}.exo-report h1{")
        show_report(ui, c, listing.value, f"<div class='exo-report'>{style}{body}</div>")

    ui._on(c, make, "write_report", do_make)
    ui._on(c, make_confirm, "write_report", do_make_confirmed)
    ui._on(c, progress, "progress_report", do_progress, view_only=True)
    ui._on(c, show, "open_report", open_report, view_only=True)
    refresh()

def show_report(ui, c: Client, name: str, content: str) -> None:
    """A report in its own panel docked left, as wide as the window leaves beside the control
    panel (which keeps the E-STOP in view), with a button that closes it."""
    client = c.handles["client"]
    old = c.handles.pop("report_panel", None)
    if old is not None:
        old.remove()
    try:
        width_px = int(client.camera.image_width)
    except (AssertionError, AttributeError):  # no camera message from this page yet
        width_px = 1280
    panel = client.gui.add_panel()
    with panel.add_tab("Report"):
        close = client.gui.add_button("Close the report")
        client.gui.add_html(content)
    panel.dock_left()
    panel.set_width(max(REPORT_MIN_WIDTH_PX, width_px - CONTROL_PANEL_PX))
    c.handles["report_panel"] = panel
    c.handles["report_where"].content = f"Report **{html.escape(name)}** is open on the left."

    def do_close(event):
        if c.handles.get("report_panel") is panel:
            c.handles.pop("report_panel").remove()
            c.handles["report_where"].content = ""

    close.on_click(do_close)
