"""Mirror therapy in the browser (issue 18, item 5): `exo-clinic serve --mock --bilateral` on
simulated time, a real headless Chromium: sign in, start a session, choose the mirror mode, run
the bilateral protocol and see both arms move in the 3D view (the scene updates the page receives
for each arm's URDF), the status line per arm, one E-STOP braking both."""

import re

import pytest
import zstandard

from tests.ui.pages import choose, click
from tests.ui.test_clinic_ui import cli, serving, shot, sign_in, status, wait_status

PASSWORD = "mira-password-1"


@pytest.fixture(scope="module")
def clinic(tmp_path_factory):
    data = tmp_path_factory.mktemp("mirror-clinic")
    r = cli("therapist", "add", "mira", "--role", "therapist", "--password-stdin", data=data, stdin=PASSWORD + "\n")
    assert r.returncode == 0, r.stderr
    r = cli("patient", "add", "P-MIR", "--side", "right", "--height", "1.74", "--mass", "75", "--upper-arm", "0.30",
            "--forearm", "0.27", "--device-height", "0.86", data=data)
    assert r.returncode == 0, r.stderr
    with serving(data, "--mock", "--bilateral") as served:
        yield served


def _scene_bytes(frames: list) -> bytes:
    """What the page received, its viser messages decompressed (zstd after viser's length header)."""
    out = b""
    for chunk in frames:
        if isinstance(chunk, str):
            continue
        i = chunk.find(b"(\xb5/\xfd")
        out += zstandard.ZstdDecompressor().decompress(chunk[i:], max_output_size=1 << 26) if i >= 0 else chunk
    return out


def test_mirror_therapy_runs_from_the_browser_and_both_arms_move(browser, clinic, artifacts_dir):
    page = browser.new_context(viewport={"width": 1280, "height": 900}).new_page()
    page.set_default_timeout(90000)
    frames: list = []
    page.on("websocket", lambda ws: ws.on("framereceived", frames.append))
    page.goto(clinic["url"])
    page.get_by_role("button", name="E-STOP").wait_for(timeout=90000)
    sign_in(page, "mira", PASSWORD)
    wait_status(page, "Enable right released, left released")  # the status line per arm
    assert "Brakes right on, left on" in status(page)
    choose(page, "Patient", "P-MIR")
    click(page, "Start session with this patient")
    page.get_by_text(re.compile(r"session \d+ started for P-MIR")).wait_for(timeout=10000)
    page.get_by_role("tab", name="Mode").click()
    choose(page, "Treatment mode", "mirror")
    page.wait_for_timeout(300)
    click(page, "Apply mode")
    wait_status(page, "Mode mirror |")
    page.get_by_role("tab", name="Protocol").click()
    choose(page, "Protocol", "mirror-reach")
    page.wait_for_timeout(300)
    before = len(frames)
    click(page, "Start protocol")
    page.get_by_text(re.compile(r"mirror-reach \(session \d+, patient P-MIR\): running; trial \d of 12")).wait_for(
        timeout=15000)
    wait_status(page, "Enable right pressed, left pressed", timeout_s=60)  # a mirrored reach: both arms released
    page.get_by_text(re.compile(r"mirror-reach \(session \d+, patient P-MIR\): running; trial 2 of 12")).wait_for(
        timeout=120000)  # the first trial done
    shot(page, artifacts_dir, "mirror")
    seen = _scene_bytes(frames[before:])
    right, left = seen.count(b"/arm_right/urdf"), seen.count(b"/arm_left/urdf")
    assert right > 20 and left > 20, (right, left)  # both arms' joints updated on the page through the reach
    wait_status(page, "Brakes right off, left off", timeout_s=60)  # the next reach under way
    click(page, "E-STOP")  # one E-STOP for both arms
    wait_status(page, "Faults estop", timeout_s=20)
    assert "Brakes right on, left on" in status(page)
    click(page, "Abort")
    page.get_by_text(re.compile(r"mirror-reach \(session \d+, patient P-MIR\): aborted")).wait_for(timeout=60000)
    page.context.close()
