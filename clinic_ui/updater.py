"""The clinic UI's updater (split from ``clinic_ui.app``): a thread that draws the server's latest
snapshot for every client at about 30 Hz, and at once when the safety state changes. It reads
snapshots only, so it never touches or slows the hardware loop; what it draws is worded by
``clinic_ui.words``."""

from __future__ import annotations

import html
import time

from clinic_ui import words
from clinic_ui.access import Client
from controller import modes as M
from controller.errors import ExoError

UPDATE_HZ = 30.0
DEVICE_PAGE_HZ = 5.0  # the force readout: readable, and a browser is not kept busy re-rendering it
PATIENTS_REFRESH_S = 2.0  # a patient added from the CLI or another browser reaches every list this soon
SUCCESS_CUE_S = 3.0  # the success cue stays this long after a completed trial, unless the next target is called


def run(ui) -> None:
    """The updater thread: a frame at UPDATE_HZ, or at once when the safety state changed."""
    period = 1.0 / UPDATE_HZ
    next_t = time.monotonic()
    while not ui._stop.is_set():
        urgent = ui._urgent.wait(max(0.0, next_t - time.monotonic()))
        ui._urgent.clear()
        if not urgent:
            next_t += period
            if next_t < time.monotonic() - period:  # fell behind: do not try to catch up
                next_t = time.monotonic()
        snap = ui._snap
        if snap:
            try:
                update(ui, snap)
            except Exception:  # a drawing error must never take the UI down
                pass
            ui.updates += 1

def loop_health(ui, snap: dict) -> dict:
    """The loop's tick rate, measured over a second of snapshots."""
    h, now, seq = ui._health, time.monotonic(), snap.get("seq")
    if h["t_wall"] is not None and seq is not None and now - h["t_wall"] >= 1.0:
        h["rate_hz"] = (seq - h["seq"]) / (now - h["t_wall"])
        h["t_wall"], h["seq"] = now, seq
    elif h["t_wall"] is None and seq is not None:
        h["t_wall"], h["seq"] = now, seq
    return h

def show_swivel_fit(ui, patient_id) -> None:
    """The patient's accepted swivel fit on the 3D arm (the predicted elbow beside the real one)."""
    from controller.swivel import Predictor

    ui._swivel_shown_for = patient_id
    fit = ui._call(ui.server.store.accepted_fit, patient_id, "mouth") if patient_id else None
    try:
        ui.scene.show_prediction(Predictor.from_dict(fit["params"]["predictor"]) if fit else None)
    except (ExoError, KeyError, TypeError):  # a stored fit this version cannot read: not drawn
        ui.scene.show_prediction(None)

def update(ui, snap: dict) -> None:
    """One frame: every client's status, banner, control state, protocol progress and device page."""
    if snap.get("patient_id") != ui._swivel_shown_for:
        show_swivel_fit(ui, snap.get("patient_id"))
    if len(ui.scenes) == 1:
        if "q_rad" in snap:
            ui.scene.update(snap["q_rad"], snap["wrench"])
    else:
        for side, scene in ui.scenes.items():
            if f"{side}.q_rad" in snap:
                scene.update(snap[f"{side}.q_rad"], snap[f"{side}.wrench"])
    status = snap.get("status", {})
    faults = [f["code"] for f in status.get("faults", [])]
    overruns = int(ui.server.health.get("overruns", 0))
    mode = words.shown_mode(status, snap.get("loop_error"))
    line, public = words.status_lines(snap, mode, faults, loop_health(ui, snap)["rate_hz"], overruns,
                                      tuple(ui.scenes) if len(ui.scenes) > 1 else ())
    banner = words.banner_html(status, snap.get("loop_error"), overruns)
    if banner:
        ui._estop_pending_until = 0.0
    elif time.monotonic() < ui._estop_pending_until:
        banner = words.pending_estop_html()
    r = ui.runner
    proto, total = words.protocol_md(r, M.REGISTRY) if r is not None else ("", 1)
    if time.monotonic() - ui._patients_t > PATIENTS_REFRESH_S:
        ui._refresh_patients()
    holder = ui.access.controller_name()
    last_end = next((e for e in reversed(snap.get("events", [])) if e.get("kind") == "trial_end"), None)
    if last_end is not None and snap.get("t_s", 0.0) - last_end.get("t_s", 0.0) > SUCCESS_CUE_S:
        last_end = None
    screen = words.patient_screen_html(r.state if r else None, r.trial if r else None, bool(snap.get("enable")),
                                       last_end, mode == "stopped")
    now = time.monotonic()
    device_due = now - ui._device_t >= 1.0 / DEVICE_PAGE_HZ or bool(faults)
    if device_due:
        ui._device_t = now
        device_md = words.device_md(status.get("faults", []), overruns, snap.get("wrench"))
    for c in list(ui.access.clients.values()):
        h = c.handles
        if "patient_screen" in h:
            set_if_changed(h["patient_screen"], "content", screen)
            continue
        if "status" in h:
            set_if_changed(h["status"], "content", line if c.signed_in else public)
        if "banner" in h and h["banner"].content != banner:
            h["banner"].content = banner
        if c.signed_in:
            show_control(ui, c, holder)
        if "protocol_md" in h and r is not None:
            set_if_changed(h["protocol_md"], "content", proto)
            set_if_changed(h["protocol_bar"], "value", 100.0 * r.done_trials / max(1, total))
        if "device_md" in h and device_due:
            set_if_changed(h["device_md"], "content", device_md)

def show_control(ui, c: Client, holder: str | None) -> None:
    """A watching client sees every control disabled and who is in control; the controller
    sees them enabled. Applied when it changes, and only once the Session folder is built (drawn
    before, the change would be recorded as shown and never reach the page being built)."""
    if "session" not in c.handles:
        return
    controlling = ui.access.controller == c.client_id
    key = (controlling, holder)
    if c.shown_controlling == key:
        return
    c.shown_controlling = key
    for handle in list(c.controls):
        try:
            handle.disabled = not controlling
        except Exception:  # removed meanwhile
            pass
    h = c.handles
    if "control_md" in h:
        h["control_md"].content = ("**In control:** you; the others watch." if controlling else
                                   f"**Watching:** {html.escape(holder)} controls the device; every control is "
                                   "disabled here. Ask for control, or wait for a release." if holder else
                                   "**Watching:** nobody controls the device; Take control to use it.")
    for name, show in (("take", not controlling and holder is None), ("ask", not controlling and holder is not None),
                       ("give", controlling)):
        if name in h:
            h[name].visible = show


def set_if_changed(handle, prop: str, value) -> None:
    """Send a property to the page only when it changed: every update is a message each
    browser must render, and a page's main thread kept busy re-rendering delays what matters
    (the E-STOP banner)."""
    if getattr(handle, prop) != value:
        setattr(handle, prop, value)
