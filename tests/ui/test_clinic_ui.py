"""The therapist's UI end to end in a real headless Chromium (Debian's package, driven by
Playwright) against `exo-clinic serve --mock` on simulated time: sign in, add a patient, switch
the treatment mode, run a short peg-in-hole protocol to its end, open its report, e-stop from a
signed-out client; a second client cannot control; a forged button event from an
unauthenticated websocket is ignored; the share tunnel and a busy port are refused. The tests
run in file order and share one server. Screenshots of each page go to test-artifacts/."""

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgspec
import pytest
import zstandard

from server.storage import reading
from server.storage.store import Store
from tests.ui.pages import area, choose, click, field, free_port

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PASSWORDS = {"anna": "anna-password-1", "ben": "ben-password-22"}
CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [1.0, 1.0, 1.0],
          "image_height": 720, "image_width": 1280, "fov": 1.3, "near": 0.01, "far": 1000.0,
          "look_at": [0.0, 0.0, 0.0], "up_direction": [0.0, 0.0, 1.0]}


def cli(*args, data, stdin=None, timeout=60):
    """The installed `exo-clinic` command (clinic_ui.cli)."""
    return subprocess.run([sys.executable, "-m", "clinic_ui.cli", "--data", str(data), *args], input=stdin,
                          capture_output=True, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT),
                          timeout=timeout)



@pytest.fixture(scope="module")
def clinic(tmp_path_factory):
    data = tmp_path_factory.mktemp("clinic")
    for user, role in (("anna", "admin"), ("ben", "therapist")):
        r = cli("therapist", "add", user, "--role", role, "--password-stdin", data=data, stdin=PASSWORDS[user] + "\n")
        assert r.returncode == 0, r.stderr
    # the README's demo command: on a machine too small for the real-time loop it chooses simulated time
    with serving(data, "--mock") as served:
        yield dict(served, pages={})


@contextlib.contextmanager
def serving(data, *args):
    """`exo-clinic serve ARGS` on a free port until the UI is up; SIGTERM afterwards (it must exit 0)."""
    port = free_port()
    log = open(data / "serve.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "clinic_ui.cli", "--data", str(data), "serve", *args,
                             "--port", str(port)], stdout=log, stderr=subprocess.STDOUT,
                            cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT))
    deadline = time.monotonic() + 180  # a cold numba cache compiles the kernels first (~45 s)
    try:
        while "clinic UI on" not in (data / "serve.log").read_text():
            assert proc.poll() is None, (data / "serve.log").read_text()
            assert time.monotonic() < deadline, "the clinic did not start in 180 s"
            time.sleep(0.2)
    except AssertionError:
        proc.kill()  # never leave a server behind
        proc.wait()
        log.close()
        raise
    yield {"url": f"http://127.0.0.1:{port}", "port": port, "data": data, "proc": proc}
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
    assert proc.returncode == 0, (data / "serve.log").read_text()


# ---------------------------------------------------------------- page helpers (and tests/ui/pages.py)




def status(page) -> str:
    text = page.get_by_text(re.compile(r"^Mode .*\|")).first.inner_text()
    return " ".join(text.replace("\xa0", " ").split())


def wait_status(page, text, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while text not in status(page):
        assert time.monotonic() < deadline, f"status never showed {text!r}: {status(page)!r}"
        page.wait_for_timeout(100)


def open_page(browser, clinic, name):
    page = browser.new_context(viewport={"width": 1280, "height": 900}).new_page()
    page.set_default_timeout(90000)  # three software-rendering pages and the mock share 2 cores
    page.goto(clinic["url"])
    page.get_by_role("button", name="E-STOP").wait_for(timeout=90000)
    clinic["pages"][name] = page
    return page


def sign_in(page, user, password=None):
    field(page, "Username").fill(user)
    field(page, "Password").fill(password or PASSWORDS[user])
    page.wait_for_timeout(200)  # the text inputs reach the server
    click(page, "Sign in")
    page.get_by_text(f"signed in as {user}").wait_for(timeout=15000)
    settle(page)


def settle(page):
    """Until the page has drawn a frame: the 3D view arrives at sign-in, and its first render in
    software WebGL (this VM, CI) holds the page's main thread for seconds."""
    page.evaluate("() => new Promise(done => requestAnimationFrame(() => requestAnimationFrame(done)))")


def wait_or_explain(locator, timeout_ms, page, clinic):
    """``locator.wait_for``; on a timeout, fail with what the page said and the server's log."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    try:
        locator.wait_for(timeout=timeout_ms)
    except PlaywrightTimeout:
        said = page.get_by_text(re.compile(r"Refused|report|written|failed")).all_inner_texts()
        log = (clinic["data"] / "serve.log").read_text()[-4000:]
        pytest.fail(f"waited {timeout_ms / 1000:.0f} s for {locator}; the page said {said!r}; server log:\n{log}")


def shot(page, artifacts_dir, name):
    page.wait_for_timeout(300)
    page.screenshot(path=os.path.join(artifacts_dir, f"ui-{name}.png"))


# ---------------------------------------------------------------- the tests
def test_a_signed_out_client_sees_only_the_estop_and_sign_in(browser, clinic, artifacts_dir):
    page = open_page(browser, clinic, "anna")
    buttons = set(page.get_by_role("button").all_inner_texts())
    assert {"E-STOP", "Sign in"} <= buttons
    assert not buttons & {"Apply mode", "Start protocol", "Add patient", "Reset faults"}
    assert page.get_by_role("tab").count() == 0
    field(page, "Username").fill("anna")
    field(page, "Password").fill("not-her-password")
    page.wait_for_timeout(200)
    click(page, "Sign in")
    page.get_by_text("wrong username or password").wait_for(timeout=10000)
    assert page.get_by_role("tab").count() == 0
    shot(page, artifacts_dir, "sign-in")


def test_sign_in_add_a_patient_and_switch_the_mode(clinic, artifacts_dir):
    page = clinic["pages"]["anna"]
    sign_in(page, "anna")
    page.get_by_text("you control the device").wait_for(timeout=5000)
    assert page.get_by_role("tab").all_inner_texts() == ["Patient", "Device", "Mode", "Protocol", "Fits", "Reports"]
    # out of range: refused, with the allowed range shown beside the field and in the message
    assert field(page, "Height [1 .. 2.3 m]").count() == 1
    log = (clinic["data"] / "serve.log").read_text()
    if len(os.sched_getaffinity(0)) < 3:  # this 2-core machine: the demo chose simulated time, and says why
        assert "loop: simulated time paced to x1 of the wall clock: this machine gives the server" in log, log
        page.get_by_text(re.compile(r"Loop chosen at start: simulated time paced to x1 .*this machine gives")).wait_for(timeout=10000)
    field(page, "Patient id").fill("P-UI-1")
    field(page, "Height [1 .. 2.3 m]").fill("7")
    page.wait_for_timeout(300)
    click(page, "Add patient")
    page.get_by_text(re.compile(r"Refused:.*height_m.*1 \.\. 2\.3 m")).wait_for(timeout=10000)
    field(page, "Height [1 .. 2.3 m]").fill("1.8")
    page.wait_for_timeout(300)
    click(page, "Add patient")
    page.get_by_text("patient P-UI-1 added").wait_for(timeout=10000)
    click(page, "Start session with this patient")
    page.get_by_text(re.compile(r"session \d+ started for P-UI-1")).wait_for(timeout=10000)
    wait_status(page, "Patient P-UI-1")
    shot(page, artifacts_dir, "patient")
    page.get_by_role("tab", name="Mode").click()
    choose(page, "Treatment mode", "gravity")
    gain = field(page, "Weight support [50 .. 100 %]")  # a therapist's label; the engineering name in the help
    gain.fill("150")
    page.wait_for_timeout(300)
    click(page, "Apply mode")
    page.get_by_text(re.compile(r"Refused: Weight support: is 150 %; allowed: 50 \.\. 100 %")).wait_for(timeout=10000)
    gain.fill("100")
    page.wait_for_timeout(300)
    click(page, "Apply mode")
    wait_status(page, "Mode gravity |")
    page.get_by_text("mode gravity: weight support 100 %").wait_for(timeout=5000)
    shot(page, artifacts_dir, "mode")
    page.get_by_role("tab", name="Device").click()
    page.get_by_text("Force sensors (N)").wait_for(timeout=5000)
    field(page, "biceps [0 .. 1000 kOhm]").fill("25")
    page.wait_for_timeout(300)
    click(page, "Check electrodes")
    page.get_by_text(re.compile(r"biceps: 25 kOhm, acceptable for easy conditions")).wait_for(timeout=5000)
    page.get_by_text("Not ready").wait_for(timeout=5000)
    shot(page, artifacts_dir, "device")


def refused(page, pattern, timeout_ms=10000):
    page.get_by_text(re.compile(r"Refused: .*" + pattern)).wait_for(timeout=timeout_ms)


def test_forms_refuse_blank_fields_exponents_nan_and_long_notes_instead_of_guessing(clinic):
    """Item 4: a blank number is refused (not the last value), 1e3 is 1000 (not 13), NaN is
    refused, a note over the limit is refused with the limit (not cut); nothing is stored."""
    page = clinic["pages"]["anna"]
    page.get_by_role("tab", name="Patient").click()
    field(page, "Patient id").fill("P-FORM")
    height, mass = field(page, "Height [1 .. 2.3 m]"), field(page, "Mass [25 .. 250 kg]")
    for typed_h, typed_m, pattern in (("", "70", r"height_m: is blank; allowed: 1 \.\. 2\.3 m"),
                                      ("1.7", "1e3", r"mass_kg: is 1000 kg; allowed: 25 \.\. 250 kg"),
                                      ("NaN", "70", r"height_m: is 'NaN', not a finite number")):
        height.fill(typed_h)
        page.wait_for_timeout(150)  # as a hand types: viser's page sends one field's edit per 50 ms (docs/decisions.md)
        mass.fill(typed_m)
        page.wait_for_timeout(300)
        click(page, "Add patient")
        refused(page, pattern)
    height.fill("1.7")
    page.wait_for_timeout(150)
    mass.fill("1e2")  # an exponent is read as the number it is
    page.wait_for_timeout(150)
    area(page, "Notes (at most 2,000 characters)").fill("x" * 2001)
    page.wait_for_timeout(400)
    click(page, "Add patient")
    refused(page, r"notes: is 2,001 characters long; allowed: at most 2,000 characters")
    ids = [p["id"] for p in json.loads(cli("patient", "list", "--json", data=clinic["data"]).stdout.splitlines()[-1])["patients"]]
    assert "P-FORM" not in ids
    area(page, "Notes (at most 2,000 characters)").fill("x" * 2000)
    page.wait_for_timeout(400)
    click(page, "Add patient")
    page.get_by_text(re.compile(r"patient P-FORM added: right arm, height 1\.7 m, mass 100 kg")).wait_for(timeout=10000)
    shown = json.loads(cli("patient", "show", "P-FORM", "--json", data=clinic["data"]).stdout.splitlines()[-1])
    assert shown["patient"]["mass_kg"] == 100.0 and len(shown["patient"]["notes"]) == 2000


def test_one_patient_per_session_and_ending_a_session_asks_first(clinic):
    """Item 3: while a protocol of one patient runs or is paused, a session for another is
    refused; the protocol cannot resume into another session; ending a session asks first."""
    page = clinic["pages"]["anna"]
    page.get_by_role("tab", name="Patient").click()
    choose(page, "Patient", "P-UI-1")
    click(page, "Start session with this patient")
    first = int(page.get_by_text(re.compile(r"session \d+ started for P-UI-1")).inner_text().split()[1])
    page.get_by_role("tab", name="Protocol").click()
    click(page, "Start protocol")
    page.get_by_text(re.compile(r"peg-in-hole-short \(session \d+, patient P-UI-1\): running")).wait_for(timeout=15000)
    click(page, "Pause")
    page.get_by_text(re.compile(r": paused; trial \d of 4 - paused by the therapist")).wait_for(timeout=15000)
    page.get_by_role("tab", name="Patient").click()
    choose(page, "Patient", "P-FORM")
    click(page, "Start session with this patient")
    refused(page, rf"starting a session: is refused: protocol peg-in-hole-short is paused in session {first} "
                  r"\(patient P-UI-1\)")
    wait_status(page, f"Patient P-UI-1 (session {first})")
    click(page, "End session")
    refused(page, r"ending the session: is refused: protocol peg-in-hole-short is paused")
    page.get_by_role("tab", name="Protocol").click()
    click(page, "Abort")
    page.get_by_text(re.compile(r"peg-in-hole-short \(session \d+, patient P-UI-1\): aborted")).wait_for(timeout=60000)
    page.get_by_role("tab", name="Patient").click()
    click(page, "End session")
    page.get_by_text(re.compile(rf"end session {first} of patient P-UI-1\?")).wait_for(timeout=10000)
    wait_status(page, f"(session {first})")  # asked, not ended
    click(page, "Yes, end the session")
    page.get_by_text(f"session {first} ended; its recording is stored").wait_for(timeout=10000)
    wait_status(page, "Patient P-UI-1 (session -)")
    choose(page, "Patient", "P-UI-1")
    # item 7: the patient page shows the session history, newest first
    page.get_by_text("Session history (newest first):").wait_for(timeout=10000)
    page.get_by_text(re.compile(rf"session {first}: \d{{4}}-\d\d-\d\d \d\d:\d\d, \d+ min, closed")).wait_for(timeout=10000)
    click(page, "Start session with this patient")
    page.get_by_text(re.compile(r"session \d+ started for P-UI-1")).wait_for(timeout=10000)


def test_a_short_peg_in_hole_protocol_runs_to_the_end_and_its_report_opens(browser, clinic, artifacts_dir):
    """Issue 14's browser test too: task-space admittance chosen and its gain changed on the Mode
    page; the short peg-in-hole runs its task-space trials with that gain, and after each trial the
    Protocol page shows its strap force and energy beside the mode's running mean."""
    page = clinic["pages"]["anna"]
    page.get_by_role("tab", name="Mode").click()
    choose(page, "Treatment mode", "task-admittance")
    # the gain's bound follows how the force is read: read as eq. 4.6's sum, 30 is too much
    field(page, "Assistance level [2 .. 70 mm/s per N]").fill("30")
    field(page, "Force read through the arm [0 .. 100 %]").fill("0")
    page.wait_for_timeout(300)
    click(page, "Apply mode")
    page.get_by_text(re.compile(r"Refused: Assistance level \(gain\): is 30 mm/s per N with 0 % of the force read "
                                r"through the arm; allowed: 2 \.\. 17 mm/s per N at that share")).wait_for(timeout=10000)
    field(page, "Assistance level [2 .. 70 mm/s per N]").fill("12")
    page.wait_for_timeout(300)
    click(page, "Apply mode")
    wait_status(page, "Mode task-admittance |")
    choose(page, "Treatment mode", "manual")
    page.wait_for_timeout(300)
    click(page, "Apply mode")
    wait_status(page, "Mode manual |")
    # the patient's screen: read-only, large type, its address printed by serve
    log = (clinic["data"] / "serve.log").read_text()
    url = re.search(r"the patient's screen \(read-only, for a display facing the patient\): (\S+)", log).group(1)
    screen = browser.new_context(viewport={"width": 1280, "height": 900}).new_page()
    screen.set_default_timeout(90000)
    screen.goto(url)
    head = screen.locator(".exo-patient-head")
    head.wait_for()
    assert head.inner_text() == "Welcome"
    ours = {"E-STOP", "Sign in", "Start protocol", "Reset faults", "Apply mode", "Take control"}
    assert not set(screen.get_by_role("button").all_inner_texts()) & ours  # (viser's own panel buttons stay)
    ours_inputs = screen.locator("input, textarea").evaluate_all(  # ours carry viser's uuids (its own: mantine-*)
        "els => els.filter(e => /^[0-9a-f]{8}-[0-9a-f]{4}-/.test(e.id)).length")
    assert ours_inputs == 0  # read-only: nothing to type into
    assert head.evaluate("e => parseFloat(getComputedStyle(e).fontSize)") >= 48  # readable from 2 m
    clinic["pages"]["patient-screen"] = screen
    page.get_by_role("tab", name="Protocol").click()
    assert field(page, "Protocol").input_value() == "peg-in-hole-short"
    click(page, "Start protocol")
    seen, deadline = set(), time.monotonic() + 240
    while not {"target", "press", "well done"} <= seen:  # the cues of a trial, in the patient's words
        assert time.monotonic() < deadline, f"the patient's screen showed only {seen}"
        text = screen.locator(".exo-patient-screen").inner_text()
        seen |= {k for k, said in (("target", "Target "), ("press", "Press and hold the enable button"),
                                   ("well done", "Well done!")) if said in text}
        screen.wait_for_timeout(100)
    shot(screen, artifacts_dir, "patient-screen")
    screen.context.close()
    page.get_by_text(re.compile(r"peg-in-hole-short \(session \d+, patient P-UI-1\): running; trial \d of 4")).wait_for(timeout=15000)
    page.get_by_text(re.compile(r"now target \d in manual")).wait_for(timeout=30000)
    shot(page, artifacts_dir, "protocol")
    page.get_by_text(re.compile(r"Last trial, target \d in manual: strap force [\d.]+ N, energy")).wait_for(timeout=120000)
    done = page.get_by_text(re.compile(r"peg-in-hole-short \(session \d+, patient P-UI-1\): done; trial 4 of 4"))
    done.wait_for(timeout=240000)
    session = int(re.search(r"session (\d+)", done.inner_text()).group(1))
    last = page.get_by_text(re.compile(r"Last trial, target \d in task-admittance: strap force ([\d.]+) N, energy "
                                       r"(-?[\d.]+) J \(\+[\d.]+ / -?[\d.]+\), [\d.]+ s\. task-admittance, mean of 2 trials: "
                                       r"([\d.]+) N"))
    last.wait_for(timeout=10000)
    force, energy, mean_force = (float(x) for x in re.search(r"strap force ([\d.]+) N, energy (-?[\d.]+) J.*mean of 2 "
                                                             r"trials: ([\d.]+) N", last.inner_text()).groups())
    assert 5.0 < force < 80.0 and 5.0 < mean_force < 80.0 and energy != 0.0
    shot(page, artifacts_dir, "protocol-trial-result")
    page.get_by_role("tab", name="Reports").click()
    click(page, "End the session and write its report")
    click(page, "Yes, end the session and write its report")
    report = page.locator(".exo-report")
    wait_or_explain(report.locator("svg").first, 120000, page, clinic)
    assert report.locator("h3").all_inner_texts()[:4] == ["Force and torque (table 4.2)", "Path length (table 4.3)",
                                                          "Completion time (table 4.4)", "Interaction energy (table 4.5)"]
    assert report.locator("div.figure svg").count() == 4
    text = report.inner_text()
    assert "manual: 2 of 2 complete" in text and "task-admittance: 2 of 2 complete" in text
    # the task-space trials ran with the therapist's gain: the recording's mode events say so
    store = Store(clinic["data"] / "clinic.db")
    try:
        rec = reading.read(store.session(session)["recording_path"])
    finally:
        store.close()
    task = [e for e in rec.events if e.get("kind") == "mode" and e.get("mode") == "task-admittance"]
    assert task and all(abs(e["params"]["gain"] - 0.012) < 1e-12 for e in task), task
    assert (clinic["data"] / "reports").is_dir() and list((clinic["data"] / "reports").glob("session-*.pdf"))
    # the report in its own panel, wide (it was a 340 px column), the E-STOP still in view and on top
    assert report.bounding_box()["width"] >= 700
    estop = page.get_by_role("button", name="E-STOP")
    box = estop.bounding_box()
    on_top = page.evaluate("([x, y]) => document.elementFromPoint(x, y).closest('button')?.innerText",
                           [box["x"] + box["width"] / 2, box["y"] + box["height"] / 2])
    assert on_top == "E-STOP"
    assert report.locator("#trials tr").count() == 5  # a header and the 4 trials, each by its session time
    shot(page, artifacts_dir, "reports")
    click(page, "Close the report")
    report.wait_for(state="detached", timeout=10000)
    # issue 15, item 6: the patient's swivel calibrated from the session's reaches, then accepted
    page.get_by_role("tab", name="Fits").click()
    click(page, "Calibrate the swivel from the last ended session")
    page.get_by_text(re.compile(r"Swivel fit v\d+ of P-UI-1 from session \d+: [\w+-]+, [\d,]+ poses, held-out "
                                r"error [\d.]+ deg")).wait_for(timeout=120000)
    shot(page, artifacts_dir, "fits")
    click(page, "Accept this swivel fit")
    page.get_by_text(re.compile(r"swivel v\d+: held-out error [\d.]+ deg \(accepted\)")).wait_for(timeout=10000)

    st = Store(clinic["data"] / "clinic.db")
    try:
        fit = st.accepted_fit("P-UI-1", "mouth")
    finally:
        st.close()
    from controller.swivel.predictor import N_PACKED

    assert fit is not None and len(fit["params"]["packed"]) == N_PACKED  # what swivel-admittance reads
    # the protocol ends in its last mode (joint-space admittance): back to manual, as a therapist would
    page.get_by_role("tab", name="Mode").click()
    choose(page, "Treatment mode", "manual")
    page.wait_for_timeout(300)
    click(page, "Apply mode")
    wait_status(page, "Mode manual |")


def test_the_emg_model_is_fitted_on_the_fits_page_with_its_progress_and_accepted(clinic, artifacts_dir):
    """Issue 16, item 3: the training protocol run and its session ended from the UI; on the Fits
    page the fit shows its progress and cost as it runs, then the held-out repetition's torques
    and scores; the therapist accepts it and EMG + admittance starts with it."""
    page = clinic["pages"]["anna"]
    page.get_by_role("tab", name="Patient").click()
    choose(page, "Patient", "P-UI-1")
    click(page, "Start session with this patient")
    session = int(page.get_by_text(re.compile(r"session \d+ started for P-UI-1")).inner_text().split()[1])
    page.get_by_role("tab", name="Fits").click()
    click(page, "Fit the EMG model from the last training session")  # no training session yet: refused, named
    refused(page, r"training session: P-UI-1 has no ended session of the emg-training protocol")
    page.get_by_role("tab", name="Protocol").click()
    choose(page, "Protocol", "emg-training")
    page.wait_for_timeout(300)
    click(page, "Start protocol")
    page.get_by_text(re.compile(rf"emg-training \(session {session}, patient P-UI-1\): done; trial 9 of 9")).wait_for(
        timeout=300000)
    page.get_by_role("tab", name="Patient").click()
    click(page, "End session")
    click(page, "Yes, end the session")
    page.get_by_text(f"session {session} ended; its recording is stored").wait_for(timeout=10000)
    page.get_by_role("tab", name="Fits").click()
    field(page, "EMG fit evaluations").fill("600")
    page.wait_for_timeout(300)
    click(page, "Fit the EMG model from the last training session")
    page.get_by_text(re.compile(rf"fitting the EMG model of P-UI-1 from session {session}")).wait_for(timeout=10000)
    bar = page.get_by_role("progressbar").last  # (the swivel's, above, may be shown too)
    bar.wait_for(timeout=60000)  # the bar, then the cost plot as the fit's lines arrive
    page.get_by_text("EMG fit: best cost").wait_for(timeout=60000)
    result = page.get_by_text(re.compile(rf"EMG fit v\d+ of P-UI-1 from session {session}: 6\d\d evaluations in "
                                         r"\d+ s; held-out R\u00b2 joint 1 -?[\d.]+, joint 2 -?[\d.]+, joint 4 -?[\d.]+"))
    wait_or_explain(result, 180000, page, clinic)
    assert float(bar.get_attribute("aria-valuenow")) == 100.0
    title = page.get_by_text("held-out repetition: joint torque")
    title.wait_for(timeout=10000)
    assert page.locator(".uplot").count() >= 2  # the cost and the held-out torques, drawn
    title.scroll_into_view_if_needed()
    shot(page, artifacts_dir, "fits-emg")
    click(page, "Accept this EMG fit")
    page.get_by_text(re.compile(r"EMG v\d+: held-out R\u00b2 -?[\d.]+ \(mean of joints 1, 2, 4\) \(accepted\)")).wait_for(
        timeout=10000)
    from controller.emg.mode import N_PACKED

    st = Store(clinic["data"] / "clinic.db")
    try:
        fit = st.accepted_fit("P-UI-1", "emg")
    finally:
        st.close()
    assert fit is not None and len(fit["params"]["packed"]) == N_PACKED and fit["source_session"] == session
    page.get_by_role("tab", name="Patient").click()  # EMG + admittance now starts for this patient
    click(page, "Start session with this patient")
    page.get_by_text(re.compile(r"session \d+ started for P-UI-1")).wait_for(timeout=10000)
    page.get_by_role("tab", name="Mode").click()
    choose(page, "Treatment mode", "emg-admittance")
    page.wait_for_timeout(300)
    click(page, "Apply mode")
    wait_status(page, "Mode emg-admittance |")
    choose(page, "Treatment mode", "manual")
    page.wait_for_timeout(300)
    click(page, "Apply mode")
    wait_status(page, "Mode manual |")
    page.get_by_role("tab", name="Patient").click()
    click(page, "End session")
    click(page, "Yes, end the session")
    page.get_by_text(re.compile(r"session \d+ ended; its recording is stored")).wait_for(timeout=10000)


def test_a_second_client_may_watch_but_not_control(browser, clinic, artifacts_dir):
    """Item 5: a watcher sees every control disabled, who controls, and may ask for control; a
    patient added from the CLI reaches every signed-in client's list."""
    page = open_page(browser, clinic, "ben")
    sign_in(page, "ben")
    page.get_by_text("signed in as ben (therapist); watching: anna controls the device").wait_for(timeout=5000)
    page.get_by_text("Watching: anna controls the device; every control is disabled here").wait_for(timeout=10000)
    for tab, names in (("Patient", ("Start session with this patient", "Add patient", "End session")),
                       ("Device", ("Reset faults", "Check electrodes")), ("Mode", ("Apply mode",)),
                       ("Protocol", ("Start protocol", "Pause", "Abort"))):
        page.get_by_role("tab", name=tab).click()
        for name in names:
            assert page.get_by_role("button", name=name, exact=True).is_disabled(), (tab, name)
    assert field(page, "Treatment mode").is_disabled()
    anna = clinic["pages"]["anna"]
    anna.get_by_role("tab", name="Mode").click()
    assert anna.get_by_role("button", name="Apply mode", exact=True).is_enabled()
    assert page.get_by_role("button", name="Take control", exact=True).count() == 0  # anna has it: ask instead
    click(page, "Ask for control")
    page.get_by_text("asked anna for control").wait_for(timeout=10000)
    anna.get_by_text("ben asks for control of the device").wait_for(timeout=10000)
    r = cli("patient", "add", "P-CLI-1", "--side", "left", "--height", "1.6", "--mass", "60", "--upper-arm", "0.28",
            "--forearm", "0.25", "--device-height", "0.8", data=clinic["data"])
    assert r.returncode == 0, r.stderr
    for p in (page, anna):
        p.get_by_role("tab", name="Patient").click()
        deadline = time.monotonic() + 15
        while True:
            field(p, "Patient").click()
            found = p.get_by_role("option", name="P-CLI-1", exact=True).count()
            p.keyboard.press("Escape")
            if found:
                break
            assert time.monotonic() < deadline, "a patient added from the CLI never reached the list"
            p.wait_for_timeout(500)
    page.wait_for_timeout(500)
    assert "Mode manual |" in status(page) and "Mode manual |" in status(anna)
    shot(page, artifacts_dir, "watcher")


def _raw_client(clinic):
    """A websocket client that never signs in (as any web page could open), past viser's
    handshake; returns the connection and the text of what the server sent it."""
    import viser
    from websockets.sync.client import connect

    ws = connect(f"ws://127.0.0.1:{clinic['port']}", subprotocols=["viser-v" + viser.__version__], max_size=None)
    ws.send(msgspec.msgpack.encode(CAMERA))
    return ws, _drain(ws, 3.0)


def _drain(ws, seconds):
    got, t_end = b"", time.monotonic() + seconds
    while time.monotonic() < t_end:
        try:
            chunk = ws.recv(timeout=0.3)
        except TimeoutError:
            continue
        i = chunk.find(b"(\xb5/\xfd")  # zstd frame after viser's length header
        got += zstandard.ZstdDecompressor().decompress(chunk[i:], max_output_size=1 << 26) if i >= 0 else chunk
    return got


def test_forged_button_events_from_an_unauthenticated_client_are_ignored(clinic):
    anna = clinic["pages"]["anna"]
    anna.get_by_role("tab", name="Mode").click()
    apply_id = anna.get_by_role("button", name="Apply mode", exact=True).get_attribute("id")
    take_id = anna.get_by_role("button", name="Release control", exact=True).get_attribute("id")
    assert apply_id and take_id
    ws, seen = _raw_client(clinic)
    assert b"E-STOP" in seen and b"Sign in" in seen and b"Apply mode" not in seen and b"Treatment mode" not in seen
    # nor the patient's arm in 3D, its forces or its targets (the signed-in pages' scenes are their own)
    assert not any(node in seen for node in (b"/arm", b"/forces", b"/swivel_circle", b"/targets")), seen[:2000]
    for uuid in (apply_id, take_id):
        ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}}))
    # and the share tunnel, which viser would open for any client
    ws.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
    after = _drain(ws, 2.0)
    ws.close()
    assert b"ShareUrlUpdated" not in after and b"/forces" not in after and b"/arm" not in after
    log = (clinic["data"] / "serve.log").read_text()
    assert "refused a client's request for a public share tunnel" in log  # our refusal ran, not viser's
    assert "Mode manual |" in status(anna)  # (anna still controls: below she resets the e-stop and sets a mode)


def test_estop_from_a_signed_out_client_stops_the_device_for_everyone(browser, clinic, artifacts_dir):
    page = open_page(browser, clinic, "guest")
    click(page, "E-STOP")
    for name in ("guest", "anna", "ben"):
        wait_status(clinic["pages"][name], "Faults estop")
        assert "Brakes on" in status(clinic["pages"][name])
    shot(page, artifacts_dir, "estop")
    # a page that has not signed in sees the device's state, never who is in it
    assert "Patient" not in status(page) and "P-UI-1" not in page.locator("body").inner_text()
    assert "Patient P-UI-1" in status(clinic["pages"]["anna"])
    anna = clinic["pages"]["anna"]
    for name in ("guest", "anna", "ben"):  # the banner, full width, with its cause in words
        banner = clinic["pages"][name].locator(".exo-safety-banner")
        banner.wait_for(timeout=10000)
        assert "E-STOP: device stopped" in banner.inner_text() and "the E-STOP was pressed" in banner.inner_text()
        assert banner.bounding_box()["width"] >= 1279
        wait_status(clinic["pages"][name], "Mode stopped |")
    anna.get_by_role("tab", name="Device").click()
    click(anna, "Bring the arm to rest")  # nothing moves while a fault is latched
    refused(anna, "return to rest: needs the faults reset first \\(estop latched\\)")
    click(anna, "Reset faults")
    anna.get_by_text("reset: cleared estop").wait_for(timeout=10000)
    wait_status(anna, "Faults none")
    assert anna.locator(".exo-safety-banner").count() == 0
    click(anna, "Bring the arm to rest")  # the mock holds its switch for the move (server/app/rest.py)
    anna.get_by_text("the arm is at rest, held there").wait_for(timeout=30000)
    wait_status(anna, "Mode pose |")


def test_the_controlling_client_leaving_puts_the_device_in_a_safe_hold(clinic):
    anna, ben = clinic["pages"]["anna"], clinic["pages"]["ben"]
    anna.get_by_role("tab", name="Patient").click()
    click(anna, "Start session with this patient")
    anna.get_by_role("tab", name="Mode").click()
    choose(anna, "Treatment mode", "gravity")
    anna.wait_for_timeout(300)
    click(anna, "Apply mode")
    wait_status(ben, "Mode gravity |")
    anna.context.close()
    wait_status(ben, "Mode hold |")
    click(ben, "Take control")  # now nobody controls: the watcher may take over
    ben.get_by_text("you control the device").wait_for(timeout=5000)


def _messages(ws, seconds):
    """Every message the server sent in ``seconds``, decoded (viser's frame: 8-byte inner size,
    8-byte compressed size, zstd-compressed msgpack {"messages": [...]}, binary buffers)."""
    out, t_end = [], time.monotonic() + seconds
    while time.monotonic() < t_end:
        try:
            chunk = ws.recv(timeout=0.3)
        except TimeoutError:
            continue
        if not isinstance(chunk, bytes) or len(chunk) < 16:
            continue
        n = int.from_bytes(chunk[8:16], "little")
        inner = zstandard.ZstdDecompressor().decompress(chunk[16:16 + n], max_output_size=1 << 26)
        out += msgspec.msgpack.decode(inner)["messages"]
    return out


def _uuid(messages, label):
    """The uuid of the newest widget with this label."""
    found = [m["uuid"] for m in messages if isinstance(m.get("props"), dict) and m["props"].get("label") == label]
    assert found, f"no widget {label!r} was sent"
    return found[-1]


def _send(ws, uuid, value):
    ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}}))
    time.sleep(0.15)  # one edit per viser's 50 ms throttle, as a page would send them


@pytest.mark.parametrize("origin", ["https://evil.example", "null"])
def test_a_page_of_another_origin_is_refused_before_it_sees_anything(clinic, origin):
    """Issue 17, item 4: a foreign site's page, or a file:// page (Origin "null"), could connect,
    try sign-ins and press E-STOP. Now only this server's own pages (and --allow-origin) connect."""
    import viser
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    before = (clinic["data"] / "serve.log").read_text()
    ws = connect(f"ws://127.0.0.1:{clinic['port']}", subprotocols=["viser-v" + viser.__version__], max_size=None,
                 origin=origin)
    got, closed = [], None
    try:
        ws.send(msgspec.msgpack.encode(CAMERA))
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end:
            try:
                chunk = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(chunk, bytes) and len(chunk) >= 16:
                n = int.from_bytes(chunk[8:16], "little")
                got += msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(
                    chunk[16:16 + n], max_output_size=1 << 26))["messages"]
    except ConnectionClosed as e:
        closed = e.rcvd.code if e.rcvd else None
    finally:
        ws.close()
    assert closed == 1008
    labels = {m["props"].get("label") for m in got if isinstance(m.get("props"), dict)}
    assert not labels & {"E-STOP", "Sign in", "Username"}
    log = (clinic["data"] / "serve.log").read_text()[len(before):]
    assert f"refused a page: origin '{origin}' is not this clinic's" in log


def test_a_signed_in_client_forging_a_mode_or_protocol_the_page_never_offered_is_refused(clinic):
    """Issue 17, item 4: viser accepts any value for a dropdown; a forged mode raised a KeyError
    in the server, a forged protocol path opened and parsed any file (pyproject.toml). Now both
    are refused with a message and a log line, and the dropdown is set back."""
    import viser
    from websockets.sync.client import connect

    ben = clinic["pages"]["ben"]
    click(ben, "Release control")
    ben.get_by_text("Watching: nobody controls the device").wait_for(timeout=10000)
    ws = connect(f"ws://127.0.0.1:{clinic['port']}", subprotocols=["viser-v" + viser.__version__], max_size=None)
    try:
        ws.send(msgspec.msgpack.encode(CAMERA))
        seen = _messages(ws, 3.0)
        _send(ws, _uuid(seen, "Username"), "anna")
        _send(ws, _uuid(seen, "Password"), PASSWORDS["anna"])
        _send(ws, _uuid(seen, "Sign in"), True)
        seen += _messages(ws, 4.0)
        _send(ws, _uuid(seen, "Take control"), True)
        seen += _messages(ws, 2.0)
        log_before = (clinic["data"] / "serve.log").read_text()
        _send(ws, _uuid(seen, "Treatment mode"), "no-such-mode")
        _send(ws, _uuid(seen, "Apply mode"), True)
        target = str(Path(ROOT) / "pyproject.toml")
        _send(ws, _uuid(seen, "Protocol"), target)
        _send(ws, _uuid(seen, "Start protocol"), True)
        said = _messages(ws, 3.0)
    finally:
        ws.close()
    text = json.dumps([m for m in said if m.get("type") != "SetBonesMessage"], default=str)
    assert re.search(r"mode: is (&#x27;|')no-such-mode(&#x27;|'), not one of the offered choices", text)
    assert re.search(r"protocol: is (&#x27;|')/\S+pyproject\.toml(&#x27;|'), not one of the offered choices", text)
    log = (clinic["data"] / "serve.log").read_text()[len(log_before):]
    assert "refused a value no page offered for mode" in log and "refused a value no page offered for protocol" in log
    assert "Traceback" not in log and "KeyError" not in log
    assert "pyproject" not in text.replace(json.dumps(target)[1:-1], "")  # nothing of the file came back
    click(ben, "Take control")  # (the raw client is gone: nobody controls)
    ben.get_by_text("you control the device").wait_for(timeout=10000)


def test_a_stranger_guessing_passwords_is_slowed_down_and_never_locks_the_therapist_out(browser, clinic):
    """Issue 17, item 4: five wrong passwords for an account locked it for 5 minutes, for
    everyone: anyone, without signing in, could lock the only admin out. Now the guessing
    connection waits longer after each wrong attempt, and the account stays open."""
    import viser
    from websockets.sync.client import connect

    ws = connect(f"ws://127.0.0.1:{clinic['port']}", subprotocols=["viser-v" + viser.__version__], max_size=None)
    try:
        ws.send(msgspec.msgpack.encode(CAMERA))
        seen = _messages(ws, 3.0)
        user, pw, button = (_uuid(seen, label) for label in ("Username", "Password", "Sign in"))
        for k in range(6):
            _send(ws, user, "anna")
            _send(ws, pw, f"guess-{k}-password")
            _send(ws, button, True)
        said = json.dumps(_messages(ws, 2.0), default=str)
    finally:
        ws.close()
    assert "wrong username or password" in said and "too many wrong sign-ins from here: try again in" in said
    page = open_page(browser, clinic, "anna-again")
    sign_in(page, "anna")  # at once: the account was not locked
    page.context.close()


def test_a_busy_port_is_refused_not_moved(clinic):
    r = cli("serve", "--mock", "--sim-speed", "0", "--port", str(clinic["port"]), data=clinic["data"], timeout=60)
    assert r.returncode == 1 and f"port {clinic['port']}" in r.stderr and "in use" in r.stderr
