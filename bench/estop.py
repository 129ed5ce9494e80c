"""How long the E-STOP takes to reach the page, under load: `exo-clinic serve --mock` (the
demo's own choice of loop), a therapist signed in and pressing E-STOP in a headless Chromium,
while other viewers watch the live arm and a client keeps trying to sign in with wrong passwords
(in another browser process, so the load runs beside the measurement).

    python bench/estop.py [--presses 20] [--viewers 5] --json

Each press, timed by the pages' own clocks (the press's pointerdown to the banner's arrival in
the DOM, no driver overhead): the banner saying the E-STOP was pressed, then the banner saying the
device stopped (the loop's report), on the pressing page and on a second viewer's page; then
Reset faults and the banner gone before the next press. Prints one JSON object with
the presses' p50, p95 and max. Target (issue 13): p95 <= 200 ms with 5 viewers and sign-in
attempts going on.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PASSWORD = "bench-password-1"
LOAD = r"""
import sys, time
from playwright.sync_api import sync_playwright
url, exe, viewers = sys.argv[1], sys.argv[2], int(sys.argv[3])
def field(page, label):
    return page.locator(f'xpath=//label[normalize-space()="{label}"]/../../..//input').first
with sync_playwright() as p:
    b = p.chromium.launch(executable_path=exe, headless=True, args=["--no-sandbox"])
    pages = []
    for _ in range(viewers):
        page = b.new_page(viewport={"width": 1024, "height": 700})
        page.set_default_timeout(180000)
        page.goto(url)
        page.get_by_role("button", name="E-STOP").wait_for()
        pages.append(page)
    print("ready", flush=True)
    attacker, n = pages[-1], 0
    while True:  # sign-in attempts for an account that does not exist (no lock-out of the bench's)
        field(attacker, "Username").fill(f"nobody{n % 7}")
        field(attacker, "Password").fill("wrong-password-%d" % n)
        attacker.get_by_role("button", name="Sign in").click()
        n += 1
        attacker.wait_for_timeout(250)
"""


WATCH = r"""() => {
  window.__exo = {press: null, banner: null, stopped: null};
  document.addEventListener("pointerdown", () => { window.__exo.press = performance.now(); }, true);
  new MutationObserver(() => {
    const b = document.querySelector(".exo-safety-banner");
    if (b && window.__exo.banner === null) window.__exo.banner = performance.now();
    if (b && b.dataset.state === "stopped" && window.__exo.stopped === null) window.__exo.stopped = performance.now();
    if (!b) { window.__exo.banner = null; window.__exo.stopped = null; }
  }).observe(document.body, {childList: true, subtree: true, attributes: true, characterData: true});
}"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def field(page, label):
    return page.locator(f'xpath=//label[normalize-space()="{label}"]/../../..//input').first


def percentile(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, round(q / 100 * (len(xs) - 1))))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presses", type=int, default=20)
    ap.add_argument("--viewers", type=int, default=5, help="viewer pages besides the pressing one (one also tries to sign in)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        sys.exit("bench/estop.py needs Debian's chromium (apt-get install -y chromium)")
    data = tempfile.mkdtemp(prefix="exo-bench-estop-")
    env = dict(os.environ, PYTHONPATH=ROOT)
    cli = [sys.executable, "-m", "clinic_ui.cli", "--data", data]
    subprocess.run(cli + ["therapist", "add", "bench", "--role", "admin", "--password-stdin"], input=PASSWORD + "\n",
                   text=True, check=True, capture_output=True, env=env, cwd=ROOT)
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = open(os.path.join(data, "serve.log"), "w")
    server = subprocess.Popen(cli + ["serve", "--mock", "--port", str(port)], stdout=log, stderr=subprocess.STDOUT,
                              env=env, cwd=ROOT)
    load = None
    try:
        deadline = time.monotonic() + 300
        while "clinic UI on" not in open(os.path.join(data, "serve.log")).read():
            if server.poll() is not None or time.monotonic() > deadline:
                sys.exit("the clinic did not start:\n" + open(os.path.join(data, "serve.log")).read())
            time.sleep(0.2)
        load = subprocess.Popen([sys.executable, "-c", LOAD, url, exe, str(max(1, args.viewers - 1))],
                                stdout=subprocess.PIPE, text=True, env=env)
        assert load.stdout.readline().strip() == "ready"
        press_ms, stopped_ms, viewer_ms = [], [], []
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=exe, headless=True, args=["--no-sandbox"])
            page = b.new_page(viewport={"width": 1280, "height": 800})
            viewer = b.new_page(viewport={"width": 1024, "height": 700})
            for pg in (page, viewer):
                pg.set_default_timeout(60000)
                pg.goto(url)
                pg.get_by_role("button", name="E-STOP").wait_for()
            field(page, "Username").fill("bench")
            field(page, "Password").fill(PASSWORD)
            page.wait_for_timeout(300)
            page.get_by_role("button", name="Sign in").click()
            page.get_by_text("signed in as bench").wait_for()
            page.get_by_role("tab", name="Device").click()
            banner_p, banner_v = page.locator(".exo-safety-banner"), viewer.locator(".exo-safety-banner")
            for pg in (page, viewer):  # in-page clocks: the press and the banner's arrival, no driver overhead
                pg.evaluate(WATCH)
            button = page.get_by_role("button", name="E-STOP")
            for k in range(args.presses):
                print(f"press {k + 1} of {args.presses}", file=sys.stderr, flush=True)
                button.wait_for()
                button.click()
                page.locator(".exo-safety-banner[data-state=stopped]").wait_for(state="visible")
                viewer.locator(".exo-safety-banner[data-state=stopped]").wait_for(state="visible")
                t_press = page.evaluate("window.__exo.press")
                press_ms.append(page.evaluate("window.__exo.banner") - t_press)
                stopped_ms.append(page.evaluate("window.__exo.stopped") - t_press)
                # the two pages' clocks share the browser's time origin (performance.timeOrigin)
                viewer_ms.append(viewer.evaluate("performance.timeOrigin + window.__exo.stopped")
                                 - page.evaluate("performance.timeOrigin") - t_press)
                page.get_by_role("button", name="Reset faults").click()
                banner_p.wait_for(state="detached")
                banner_v.wait_for(state="detached")
                page.wait_for_timeout(random.uniform(300, 800))
            b.close()
        out = {"presses": args.presses, "viewers": args.viewers, "sign_in_attempts": True,
               "loop": next((line.split("loop: ", 1)[1].strip() for line in open(os.path.join(data, "serve.log"))
                             if line.startswith("loop: ")), None)}
        for name, xs in (("pressed_shown_on_pressing_page", press_ms), ("stopped_shown_on_pressing_page", stopped_ms),
                         ("stopped_shown_on_viewer_page", viewer_ms)):
            out[name] = {"p50_ms": round(statistics.median(xs), 1), "p95_ms": round(percentile(xs, 95), 1),
                         "max_ms": round(max(xs), 1)}
        print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    finally:
        if load is not None:
            load.kill()
            load.wait()
        server.send_signal(signal.SIGTERM)
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()
        shutil.rmtree(data, ignore_errors=True)


if __name__ == "__main__":
    main()
