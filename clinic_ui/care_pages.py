"""The clinic UI's patient and device pages (split from ``clinic_ui.app``): patients, sessions
and their history; faults, tare and the electrode check. Each builder takes the ``ClinicUI`` it
serves, the client and its GUI."""

from __future__ import annotations

import html
import time

from clinic_ui import electrodes, forms, words
from clinic_ui.access import Client
from controller.errors import InputError
from server.app import rest
from server.storage.store import NOTES_MAX_CHARS, PATIENT_RANGES

MUSCLES = ("biceps", "triceps", "pectoralis sternal", "pectoralis clavicular", "deltoid clavicular",
           "deltoid acromial", "deltoid scapular")  # the electrode check's channels (section 6.2.1)

# ---------------------------------------------------------------- patient
def patient_page(ui, c: Client, g) -> None:
    ids = list(ui._patient_ids())
    pick = g.add_dropdown("Patient", tuple(ids) or ("(none yet)",))  # watchers may browse (reports)
    history = g.add_markdown("")
    start = g.add_button("Start session with this patient")
    end = g.add_button("End session")
    confirm = g.add_button("Yes, end the session", color="orange", visible=False)
    cancel = g.add_button("Keep the session open", visible=False)
    g.add_markdown("**New patient** (a pseudonymous id, never a name)")
    pid = ui._ctl(c, g.add_text("Patient id", ""))
    side = ui._ctl(c, g.add_dropdown("Side", ("right", "left")))
    nums = {}
    defaults = {"height_m": 1.75, "mass_kg": 75.0, "upper_arm_m": 0.30, "forearm_m": 0.27, "device_height_m": 0.85}
    labels = {"height_m": "Height", "mass_kg": "Mass", "upper_arm_m": "Upper arm", "forearm_m": "Forearm",
              "device_height_m": "Device height"}
    for key, (lo, hi, unit) in PATIENT_RANGES.items():
        nums[key] = (ui._ctl(c, g.add_text(forms.range_label(labels[key], lo, hi, unit), forms.show_number(defaults[key]),
                                             hint=f"allowed {lo:g} .. {hi:g}{unit}")), lo, hi, unit)
    notes = ui._ctl(c, g.add_text(f"Notes (at most {NOTES_MAX_CHARS:,} characters)", "", multiline=True,
                                    hint="clinical notes; no names"))
    add = g.add_button("Add patient")
    c.handles.update(patient_pick=pick, end_confirm=confirm, end_cancel=cancel, history=history)

    def show_history(_=None):
        history.content = history_md(ui, pick.value)

    pick.on_update(lambda e: ui.access.may_view(e.client_id, "patient_history") and show_history())
    show_history()

    def do_start(event):
        if pick.value not in ui._patient_ids():
            raise InputError("patient", "is not chosen", "a patient from the list, or add one")
        sid = ui._call(ui.server.select_patient, pick.value)
        show_history()
        ui._say(c, f"session {sid} started for {html.escape(pick.value)}; recording")

    def do_end(event):
        sid = ui.server.session_id
        if sid is None:
            raise InputError("session", "is not open", "start a session first")
        ui._call(ui.server.protocol_blocks, "ending the session")
        confirm.visible = cancel.visible = True
        ui._say(c, f"end session {sid} of patient {html.escape(str(ui.server.patient_id))}? Its recording is "
                     "closed and kept. Confirm or keep it open below.")

    def do_confirm(event):
        confirm.visible = cancel.visible = False
        sid = ui.server.session_id
        if sid is None:
            raise InputError("session", "is not open", "start a session first")
        ui._call(ui.server.protocol_blocks, "ending the session")
        ui._call(ui.server.end_session)
        show_history()
        ui._say(c, f"session {sid} ended; its recording is stored")

    def do_cancel(event):
        confirm.visible = cancel.visible = False
        ui._say(c, "the session stays open")

    def do_add(event):
        values = {k: forms.parse_number(h.value, k, lo, hi, unit) for k, (h, lo, hi, unit) in nums.items()}
        text = forms.check_text(notes.value, "notes", NOTES_MAX_CHARS)
        p = ui._call(ui.server.add_patient, patient_id=pid.value.strip(), side=ui._choice(c, side, "side"),
                       notes=text, **values)
        ui._refresh_patients(select={c.client_id: p.id})
        # the values as stored, in words: what the therapist sees is what the server took
        took = ", ".join(f"{labels[k].lower()} {values[k]:g}{nums[k][3]}" for k in nums)
        ui._say(c, f"patient {html.escape(p.id)} added: {html.escape(side.value)} arm, {html.escape(took)}")

    ui._on(c, start, "start_session", do_start)
    ui._on(c, end, "end_session", do_end)
    ui._on(c, confirm, "end_session", do_confirm)
    ui._on(c, cancel, "end_session", do_cancel)
    ui._on(c, add, "add_patient", do_add)

def history_md(ui, patient_id: str) -> str:
    """The chosen patient's sessions, newest first: when, how long, how it ended, the reports."""
    if patient_id not in ui._patients:
        return ""
    sessions = ui._call(ui.server.store.sessions, patient_id)
    reports = {r["session_id"] for r in ui._call(ui.server.store.reports, patient_id) if r.get("session_id")}
    if not sessions:
        return "**Session history:** no sessions yet"
    lines = []
    for r in reversed(sessions[-10:]):
        when = time.strftime("%Y-%m-%d %H:%M", time.localtime(r["started_s"]))
        minutes = f", {(r['ended_s'] - r['started_s']) / 60:.0f} min" if r.get("ended_s") else ""
        lines.append(f"- session {r['id']}: {when}{minutes}, {r['status']}"
                     + (", report written" if r["id"] in reports else ""))
    more = f"\n\n({len(sessions) - 10} earlier)" if len(sessions) > 10 else ""
    return "**Session history** (newest first):\n\n" + "\n".join(lines) + more

# ---------------------------------------------------------------- device check
def device_page(ui, c: Client, g) -> None:
    c.handles["device_md"] = g.add_markdown("")
    reset = g.add_button("Reset faults")
    tare = g.add_button("Zero force sensors (arm relaxed, not touching)")
    back = g.add_button("Bring the arm to rest", hint="The device carries the arm down to its rest posture at a "
                        "bounded speed while the enable switch is held (after a fault, before a manual trial)")
    g.add_markdown("**EMG electrodes** (section 6.1.1, table 6.1): impedance of each pair, kOhm")
    imp = [ui._ctl(c, g.add_text(forms.range_label(m, 0, electrodes.MAX_ENTRY_KOHM, " kOhm"), "0",
                                   hint="below 10 kOhm to start (chapter 6)")) for m in MUSCLES]
    check = g.add_button("Check electrodes")
    verdict = g.add_markdown("")

    def do_reset(event):
        before = list(ui.server.status.get("faults", []))
        ok = ui._reset_and_wait()
        after = list(ui.server.status.get("faults", []))
        ui._say(c, html.escape(words.reset_report(before, after, ui.server.health.get("overruns", 0))
                                 + ("" if ok else " (the loop has not answered yet)")))

    def do_tare(event):
        ui._call(ui.server.tare)
        ui._say(c, "force sensors zeroed")

    def do_rest(event):
        runner = ui.runner
        if runner is not None and runner.state == "running":
            raise InputError("return to rest", f"would move the arm under {runner.protocol.name}'s trials",
                             "the protocol paused or ended first (Pause on the Protocol page)")
        srv = ui.server
        hold = srv.config.device == "mock"  # nobody's hand is on the mock's switch

        def ended(task):  # on the server's loop, when the return ends
            failed = "cancelled" if task.cancelled() else task.exception()
            ui._say(c, html.escape(f"return to rest failed: {failed}" if failed else words.rest_report(task.result())))

        def start():
            rest.begin(srv, hold_switch=hold).add_done_callback(ended)

        ui._say(c, html.escape(words.rest_started(hold)))
        ui._call(start)  # a refusal (faults latched, two arms) replaces the message

    def do_check(event):
        lines, ok_all = [], True
        values = [forms.parse_number(h.value, f"impedance of {m}", 0, electrodes.MAX_ENTRY_KOHM, " kOhm")
                  for m, h in zip(MUSCLES, imp)]
        for m, v in zip(MUSCLES, values):
            label, ok = electrodes.rate(v, f"impedance of {m}")
            ok_all &= ok
            lines.append(f"- {m}: {v:g} kOhm, {label}{'' if ok else ' - prepare the skin again'}")
        verdict.content = "\n".join(lines) + ("\n\n**All pairs below 10 kOhm.**" if ok_all else
                                              "\n\n**Not ready:** every pair must be below 10 kOhm.")
        ui._call(ui.server.event, "electrode_check", impedance_kohm=values, ok=ok_all)

    ui._on(c, reset, "reset", do_reset)
    ui._on(c, tare, "tare", do_tare)
    ui._on(c, back, "return_to_rest", do_rest)
    ui._on(c, check, "electrode_check", do_check)
