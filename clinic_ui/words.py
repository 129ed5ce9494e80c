"""The device's state in a therapist's words: every latched fault with its cause, the safety
banner, what a reset cleared, the status bar, a protocol's progress. Pure functions over the server's snapshot, no viser."""

from __future__ import annotations

import html

import numpy as np

CAUSE = {
    "estop": "the E-STOP was pressed",
    "joint_position": "a joint went past its limit",
    "joint_velocity": "a joint moved faster than its limit",
    "joint_acceleration": "a joint accelerated harder than normal motion can (a collision or a runaway)",
    "drive": "a motor drive reports a fault",
    "stale_feedback": "the device stopped sending fresh data",
    "sensor_nan": "a force sensor sends invalid numbers",
    "sensor_saturated": "a force sensor is at the end of its range (too much force at a strap)",
    "sensor_stuck": "a force sensor's reading froze",
    "sensor_jump": "a force sensor's reading jumped more than a real force can",
    "loop_overrun": "the loop missed {overruns:,} periods: this machine is overloaded",
    "server_watchdog": "the clinic server stopped answering the hardware loop",
    "angle_nan": "a joint angle reading is invalid",
    "client_lost": "the therapist's browser in control went away",
    "arms_too_close": "the two arms came too close to each other",
    "strap_force": "the force at one of the straps passed its limit",
    "loop_stalled": "the hardware loop stopped ticking and was ended",
    "loop_dead": "the hardware loop process stopped",
}

# faults a reset leaves latched while their cause is still present (server.realtime.safety.reset)
WAIT_FOR_CAUSE = {"stale_feedback": "the device still sends no fresh data",
                  "drive": "a drive still reports its fault; check the drive and its cable"}


def cause(code: str, overruns: int = 0) -> str:
    return CAUSE.get(code, code.replace("_", " ")).format(overruns=overruns)


def faults_in_words(faults: list[dict], overruns: int = 0) -> list[str]:
    """One line per latched fault: its cause, then the supervisor's detail (which joint or
    sensor, the allowed range)."""
    lines = []
    for f in faults:
        text = cause(f["code"], overruns)
        detail = f.get("message") or ""
        arm = f" ({f['arm']} arm)" if f.get("arm") else ""
        lines.append(text + arm + (f" - {detail}" if detail and f["code"] != "loop_overrun" else ""))
    return lines


def shown_mode(status: dict, loop_error: str | None) -> str:
    """The mode as the status line shows it: "stopped" while a fault is latched or the loop is gone."""
    if loop_error or status.get("faults"):
        return "stopped"
    return str(status.get("mode", "?"))


BANNER_STYLE = ("position:fixed;left:0;right:0;bottom:0;z-index:100000;pointer-events:none;"
                "background:#b71c1c;color:#fff;font:600 22px/1.35 sans-serif;padding:14px 22px;"
                "box-shadow:0 -2px 12px rgba(0,0,0,.4)")


def banner_html(status: dict, loop_error: str | None, overruns: int = 0) -> str:
    """The full-width safety banner, or "" when nothing is latched. Fixed to the bottom of the
    window (it never covers the E-STOP) and transparent to clicks."""
    faults = status.get("faults") or []
    if not faults and not loop_error:
        return ""
    estop = any(f["code"] == "estop" for f in faults)
    head = "E-STOP: device stopped" if estop else "FAULT: device stopped"
    lines = faults_in_words(faults, overruns)
    if loop_error:
        lines.append(loop_error)
    body = "<br>".join(html.escape(s) for s in lines)
    return (f"<div class='exo-safety-banner' data-state='stopped' role='alert' style='{BANNER_STYLE}'>{head} "
            "(zero torque, brakes on)"
            f"<div style='font-size:17px;font-weight:500'>{body}</div>"
            "<div style='font-size:15px;font-weight:400'>When the cause is gone: Device page, Reset faults.</div></div>")


def pending_estop_html() -> str:
    """Shown on every page the moment the E-STOP is pressed, until the loop reports the stop."""
    return (f"<div class='exo-safety-banner' data-state='pending' role='alert' style='{BANNER_STYLE}'>"
            "E-STOP pressed: stopping the device</div>")


def reset_report(before: list[dict], after: list[dict], overruns: int = 0) -> str:
    """What a reset cleared and what is still latched, and why."""
    gone = [f["code"] for f in before if f["code"] not in {a["code"] for a in after}]
    parts = ["reset: cleared " + (", ".join(gone) if gone else "nothing (no fault was latched)")]
    for f in after:
        why = WAIT_FOR_CAUSE.get(f["code"], "its cause is still present: " + cause(f["code"], overruns))
        parts.append(f"still latched: {f['code']} ({why})")
    return "; ".join(parts)


def rest_started(switch_held: bool) -> str:
    """What the therapist is told as the return to rest starts (server/app/rest.py)."""
    switch = ("the mock holds its enable switch for the move" if switch_held else
              "hold the enable switch until the arm stops; releasing it brakes the arm where it is")
    return f"bringing the arm to rest at the Move to a pose mode's speed: {switch}"


def rest_report(outcome: dict) -> str:
    """How the return to rest ended (its ``returned_to_rest`` event)."""
    if outcome.get("arrived"):
        return "the arm is at rest, held there (Move to a pose); choose the next mode on the Mode page"
    why = {"fault": "a fault stopped it (" + ", ".join(map(str, outcome.get("faults") or [])) + "): the arm is braked",
           "mode changed": "another mode was chosen",
           "timeout": "it did not arrive in time (was the enable switch held?): the arm is where it stopped"}
    return "return to rest ended short of rest: " + why.get(outcome.get("stopped"), str(outcome.get("stopped")))


BIG = "font:700 64px/1.2 sans-serif"
MID = "font:600 40px/1.3 sans-serif"


def patient_screen_html(state: str | None, trial: dict | None, enable: bool, last_end: dict | None,
                        stopped: bool) -> str:
    """The patient's screen: the current target, a cue to press the enable button, a success cue
    after a completed trial; large enough to read from 2 m (64 px headings). No names, no
    numbers a patient need not read."""
    if stopped:
        head, cue, color = "Please relax", "The device has stopped. Your therapist will help you.", "#b71c1c"
    elif trial:  # a called target comes before the last trial's success cue
        head = f"Target {html.escape(str(trial.get('target', '')))}"
        cue = ("Move to the target, then back to the start. Release the button at the end." if enable else
               "Press and hold the enable button to start.")
        color = "#0d47a1"
    elif last_end is not None and last_end.get("status") == "complete":
        head, cue, color = "Well done!", "Target reached. Rest a moment.", "#1b5e20"
    elif state == "paused":
        head, cue, color = "Short pause", "Your therapist will continue soon.", "#424242"
    else:
        head, cue, color = "Welcome", "Your therapist will start the exercise.", "#424242"
    return (f"<div class='exo-patient-screen' style='color:{color};padding:12px'>"
            f"<div class='exo-patient-head' style='{BIG}'>{head}</div>"
            f"<div class='exo-patient-cue' style='{MID};margin-top:16px'>{cue}</div></div>")


def switches_line(snap: dict, sides: tuple = ()) -> str:
    """The enable switch and the brakes for the status line: per arm on a two-arm device."""
    if not sides:
        return (f" &nbsp;|&nbsp; **Enable** {'pressed' if snap.get('enable') else 'released'}"
                f" &nbsp;|&nbsp; **Brakes** {'on' if snap.get('brakes') else 'off'}")
    enable = ", ".join(f"{s} {'pressed' if snap.get(f'{s}.enable') else 'released'}" for s in sides)
    brakes = ", ".join(f"{s} {'on' if snap.get(f'{s}.brakes') else 'off'}" for s in sides)
    return f" &nbsp;|&nbsp; **Enable** {enable} &nbsp;|&nbsp; **Brakes** {brakes}"


def trial_result_md(result: dict | None, means: dict | None) -> str:
    """The Protocol page's line on the trial that just ended (``ProtocolRunner.results``): its
    strap force, interaction energy and time, beside its mode's running mean over the complete
    trials so far (``ProtocolRunner.mode_means``)."""
    if not result:
        return ""
    status = "" if result["status"] == "complete" else f" ({html.escape(str(result['status']))}: not in the mean)"
    line = (f"**Last trial**, target {html.escape(str(result['target']))} in {html.escape(str(result['mode']))}{status}: "
            f"strap force {result['force_mean_n']:.1f} N, energy {result['energy_j']:.2f} J "
            f"(+{result['energy_pos_j']:.2f} / {result['energy_neg_j']:.2f}), {result['duration_s']:.2f} s")
    if means:
        line += (f". **{html.escape(str(result['mode']))}, mean of {means['trials']} trial"
                 f"{'s' if means['trials'] != 1 else ''}**: {means['force_mean_n']:.1f} N, {means['energy_j']:.2f} J "
                 f"(+{means['energy_pos_j']:.2f} / {means['energy_neg_j']:.2f}), {means['duration_s']:.2f} s")
    return line


def status_lines(snap: dict, mode: str, faults: list[str], rate_hz: float, overruns: int, sides: tuple = ()) -> tuple:
    """The status bar: (for a signed-in page, for a page that has not signed in: the device,
    never who is in it nor a recording's path, which is named by patient)."""
    line = (f"**Mode** {mode} &nbsp;|&nbsp; **Faults** "
            + (f"<span style='color:#c0392b'>{', '.join(faults)}</span>" if faults else "none")
            + switches_line(snap, sides)
            + (f" &nbsp;|&nbsp; **Loop** real time, {rate_hz:.0f} Hz, {overruns} overruns" if snap.get("realtime") else
               " &nbsp;|&nbsp; **Simulated time** " + (f"x{snap['sim_speed']:g}" if snap.get("sim_speed") else
                                                       "as fast as possible") + f", {rate_hz:.0f} ticks/s"))
    public = line
    line += f" &nbsp;|&nbsp; **Patient** {snap.get('patient_id') or '-'} (session {snap.get('session_id') or '-'})"
    if snap.get("loop_choice"):
        more = f"\n\n<small>Loop chosen at start: {html.escape(snap['loop_choice'])}</small>"
        line, public = line + more, public + more
    if snap.get("loop_error"):
        more = f"\n\n**Loop stopped:** {html.escape(str(snap['loop_error']))}"
        line, public = line + more, public + more
    if snap.get("recording_error"):
        line += f"\n\n**Recording failed:** {html.escape(str(snap['recording_error']))}"
        public += "\n\n**Recording failed**: the device is stopped (sign in for the details)"
    return line, public


def protocol_md(r, registry) -> tuple:
    """A protocol runner's progress in words and its number of trials (modes not in ``registry``,
    unavailable, run none); the last trial's result beside its mode's running mean."""
    built = [m for m in r.protocol.modes if m in registry]
    total = r.protocol.trials() // len(r.protocol.modes) * len(built)
    trial = r.trial or {}
    text = (f"**{r.protocol.name}** (session {r.session_id}, patient {html.escape(str(r.patient_id))}): "
            f"{r.state}; trial {r.done_trials} of {total}"
            + (f" - **{html.escape(r.pause_reason)}**" if r.state == "paused" and r.pause_reason else "")
            + (f"; now target {trial.get('target')} in {trial.get('mode')}: {html.escape(trial.get('instruction', ''))}"
               if trial else "") + (f"; unavailable: {', '.join(r.unavailable)}" if r.unavailable else ""))
    if r.results:
        last = r.results[-1]
        text += "\n\n" + trial_result_md(last, r.mode_means(last["mode"]))
    return text, total


def device_md(faults: list[dict], overruns: int, wrench) -> str:
    """The Device page: the latched faults in words and each force sensor's force (N)."""
    w = np.asarray(wrench if wrench is not None else np.zeros(24), dtype=float).reshape(4, 6)
    return ("**Faults:** " + ("; ".join(html.escape(t) for t in faults_in_words(faults, overruns)) or "none")
            + "\n\n**Force sensors (N):** "
            + ", ".join(f"{n} {np.linalg.norm(w[k, :3]):.1f}" for k, n in enumerate(("upper arm", "forearm", "handle", "tip"))))
