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
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import subprocess  # noqa: E402

from browser_clinic import ENV, chromium, click, open_session, running_clinic, sign_in  # noqa: E402

PASSWORD = "bench-password-1"
LOAD = r"""
import sys, time
from playwright.sync_api import sync_playwright
from tests.ui.pages import field
url, exe, viewers = sys.argv[1], sys.argv[2], int(sys.argv[3])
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
  window.__exo = {press: null, click: null, banner: null, stopped: null, busy: []};
  document.addEventListener("pointerdown", () => { window.__exo.press = performance.now(); window.__exo.busy = []; }, true);
  document.addEventListener("click", () => { window.__exo.click = performance.now(); }, true);
  new PerformanceObserver((l) => { for (const e of l.getEntries()) window.__exo.busy.push([e.startTime, e.duration]); })
    .observe({type: "longtask"});
  new MutationObserver(() => {
    const b = document.querySelector(".exo-safety-banner");
    if (b && window.__exo.banner === null) window.__exo.banner = performance.now();
    if (b && b.dataset.state === "stopped" && window.__exo.stopped === null) window.__exo.stopped = performance.now();
    if (!b) { window.__exo.banner = null; window.__exo.stopped = null; }
  }).observe(document.body, {childList: true, subtree: true, attributes: true, characterData: true});
}"""


def percentile(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, round(q / 100 * (len(xs) - 1))))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presses", type=int, default=20)
    ap.add_argument("--viewers", type=int, default=5, help="viewer pages besides the pressing one (one also tries to sign in)")
    ap.add_argument("--moving", action="store_true",
                    help="press mid-reach: a peg-in-hole protocol runs and each press comes while the arm moves")
    ap.add_argument("--query", default="", help="appended to the pages' address, e.g. ?fixedDpr=0.5 (viser's render scale)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    exe = chromium()
    load = None
    with running_clinic("exo-bench-estop-", "bench", PASSWORD) as clinic:
        url = clinic["url"]
        try:
            load = subprocess.Popen([sys.executable, "-c", LOAD, url, exe, str(max(1, args.viewers - 1))],
                                    stdout=subprocess.PIPE, text=True, env=ENV)
            assert load.stdout.readline().strip() == "ready"
            press_ms, stopped_ms, viewer_ms, click_ms, busy_ms = [], [], [], [], []
            with sync_playwright() as p:
                b = p.chromium.launch(executable_path=exe, headless=True, args=["--no-sandbox"])
                page = b.new_page(viewport={"width": 1280, "height": 800})
                viewer = b.new_page(viewport={"width": 1024, "height": 700})
                for pg in (page, viewer):
                    pg.set_default_timeout(60000)
                    pg.goto(url + args.query)
                    pg.get_by_role("button", name="E-STOP").wait_for()
                sign_in(page, "bench", PASSWORD)
                if args.moving:  # a patient, a session and a protocol whose trials move the arm
                    open_session(page, "BENCH-1", "peg-in-hole")
                    page.wait_for_timeout(300)
                    click(page, "Start protocol")
                else:
                    page.get_by_role("tab", name="Device").click()
                banner_p, banner_v = page.locator(".exo-safety-banner"), viewer.locator(".exo-safety-banner")
                for pg in (page, viewer):  # in-page clocks: the press and the banner's arrival, no driver overhead
                    pg.evaluate(WATCH)
                button = page.get_by_role("button", name="E-STOP")
                for k in range(args.presses):
                    print(f"press {k + 1} of {args.presses}", file=sys.stderr, flush=True)
                    button.wait_for()
                    if args.moving:  # mid-reach: the patient holds the enable button, the arm on its way
                        page.get_by_text("Enable pressed").wait_for(timeout=120000)
                        page.wait_for_timeout(random.uniform(300, 1500))
                    button.click()
                    page.locator(".exo-safety-banner[data-state=stopped]").wait_for(state="visible")
                    viewer.locator(".exo-safety-banner[data-state=stopped]").wait_for(state="visible")
                    t_press = page.evaluate("window.__exo.press")
                    press_ms.append(page.evaluate("window.__exo.banner") - t_press)
                    stopped_ms.append(page.evaluate("window.__exo.stopped") - t_press)
                    click_ms.append(page.evaluate("window.__exo.click") - t_press)
                    # the pressing page's main thread busy (long tasks, > 50 ms) between the press and the banner
                    busy_ms.append(page.evaluate("""() => window.__exo.busy.filter(([t, d]) => t + d > window.__exo.press
                        && t < window.__exo.stopped).reduce((a, [t, d]) => a + d, 0)"""))
                    # the two pages' clocks share the browser's time origin (performance.timeOrigin)
                    viewer_ms.append(viewer.evaluate("performance.timeOrigin + window.__exo.stopped")
                                     - page.evaluate("performance.timeOrigin") - t_press)
                    if args.moving:
                        page.get_by_role("tab", name="Device").click()
                    page.get_by_role("button", name="Reset faults").click()
                    banner_p.wait_for(state="detached")
                    banner_v.wait_for(state="detached")
                    if args.moving:  # the E-STOP paused the protocol: go on with it
                        page.get_by_role("tab", name="Protocol").click()
                        page.wait_for_timeout(500)
                        click(page, "Resume")
                    page.wait_for_timeout(random.uniform(300, 800))
                b.close()
            out = {"presses": args.presses, "viewers": args.viewers, "sign_in_attempts": True, "moving": args.moving,
                   "loop": clinic["loop"]}
            for name, xs in (("pressed_shown_on_pressing_page", press_ms), ("stopped_shown_on_pressing_page", stopped_ms),
                             ("stopped_shown_on_viewer_page", viewer_ms), ("press_to_click_on_pressing_page", click_ms),
                             ("long_tasks_before_banner_on_pressing_page", busy_ms)):
                out[name] = {"p50_ms": round(statistics.median(xs), 1), "p95_ms": round(percentile(xs, 95), 1),
                             "max_ms": round(max(xs), 1)}
            print(json.dumps(out) if args.json else json.dumps(out, indent=2))
        finally:
            if load is not None:
                load.kill()
                load.wait()

if __name__ == "__main__":
    main()
