"""One session of the UI benchmark (bench/ui.py runs it without and with a browser, and with a control): the
clinic server in real time on the mock device (patient p01, recording on, gravity mode) with its
viser UI and, with --browser, a headless Chromium signed in and watching (with --burner, as a
control, a busy Python loop instead, pinned like the browser off the loop's CPU). Prints the session's
recording path as JSON; bench/ui.py reads the loop's figures from it."""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from clinic_ui.app import ClinicUI  # noqa: E402
from server.app.clinic import ClinicServer, ServerConfig  # noqa: E402
from tests.ui.pages import free_port  # noqa: E402

PASSWORD = "bench-password-1"
BROWSER = r"""
import sys, time
from playwright.sync_api import sync_playwright
from tests.ui.pages import field
url, exe, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
with sync_playwright() as p:
    b = p.chromium.launch(executable_path=exe, headless=True, args=["--no-sandbox"])
    page = b.new_page(viewport={"width": 1024, "height": 700})
    page.set_default_timeout(180000)  # one core for the server, the mock and a software-rendering browser
    page.goto(url)
    page.get_by_role("button", name="Sign in").wait_for()
    field(page, "Username").fill("bench"); field(page, "Password").fill("%s")
    page.wait_for_timeout(300)
    page.get_by_role("button", name="Sign in").click()
    page.get_by_text("signed in as bench").wait_for()
    print("ready", flush=True)
    time.sleep(seconds)
    b.close()
""" % PASSWORD



BURNER = "while True: pass"  # a control: one busy core that is not a browser


async def session(seconds: float, with_browser: bool, with_burner: bool = False) -> dict:
    data = tempfile.mkdtemp(prefix="exo-bench-ui-")
    server = ClinicServer(ServerConfig(realtime=True, data_dir=data, device_options={"patient": "p01_mild"}))
    await server.start()
    await asyncio.to_thread(server.store.add_therapist, "bench", PASSWORD, "therapist")
    server.add_patient(patient_id="BENCH", side="right", height_m=1.74, mass_kg=75, upper_arm_m=0.3, forearm_m=0.27,
                       device_height_m=0.86)
    port = free_port()
    ui = ClinicUI(server, port=port)
    await ui.start()
    browser = burner = None
    loop_cpu = server.runner.info["setup"].get("cpu")
    cpus = sorted(set(range(os.cpu_count() or 1)) - ({loop_cpu} if loop_cpu is not None else set()))
    pin_off_loop = (lambda: os.sched_setaffinity(0, cpus)) if cpus else None
    try:
        if with_burner:
            burner = subprocess.Popen([sys.executable, "-c", BURNER], preexec_fn=pin_off_loop)
        if with_browser:
            exe = shutil.which("chromium") or shutil.which("chromium-browser")
            browser = subprocess.Popen([sys.executable, "-c", BROWSER, f"http://127.0.0.1:{port}", exe,
                                        str(seconds + 30)], stdout=subprocess.PIPE, stderr=open(os.path.join(data, "browser.log"), "w"), text=True,
                                       preexec_fn=pin_off_loop, env=dict(os.environ, PYTHONPATH=ROOT))
            line = await asyncio.to_thread(browser.stdout.readline)
            if "ready" not in line:
                raise RuntimeError("the benchmark's browser did not sign in: " + open(os.path.join(data, "browser.log")).read()[-2000:])
        await asyncio.sleep(2.0)  # start-up over (the processes, the UI, the browser's first load)
        server.select_patient("BENCH")  # the measured session starts once the browser watches
        server.set_mode("gravity")
        frames0 = ui.updates
        await asyncio.sleep(seconds)
        frames = ui.updates - frames0
        path = server.recorder.path
    finally:
        for child in (browser, burner):
            if child is not None:
                child.kill()
                child.wait()
        ui.stop()
        await server.stop()
    return {"recording": str(path), "ui_frames_per_s": frames / seconds, "browser": with_browser,
            "burner": with_burner, "loop_cpu": loop_cpu, "loop_stats": server.runner.stats}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--browser", action="store_true")
    p.add_argument("--burner", action="store_true", help="a busy Python loop on the other cores (a control)")
    a = p.parse_args()
    print(json.dumps(asyncio.run(session(a.seconds, a.browser, a.burner))))


if __name__ == "__main__":
    main()
