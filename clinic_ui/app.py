"""The therapist's browser UI: a viser application, pages and widgets only. Every action goes
through the clinic server's facade (``server.app.ClinicServer``), marshalled onto the server's
asyncio loop; the UI reads only snapshots, throttled to about 30 Hz by its own updater thread,
so it never touches or slows the hardware loop (which runs in its own process). This module
holds the application and sign-in; the updater thread is ``clinic_ui.updater``; the patient and device pages are in
``clinic_ui.care_pages``, the therapy pages (mode, protocol, fits, reports) in
``clinic_ui.therapy_pages``.

Access control (viser has none): bound to 127.0.0.1 by default; a port in use is refused, never
silently replaced; the share-tunnel request is refused server-side; every client starts signed
out and sees only the status bar and the e-stop; controls are built per client after sign-in
and every callback checks again (``clinic_ui.access``), so an unauthenticated client's events
are ignored even if it forges them.
"""

from __future__ import annotations

import asyncio
import html
import importlib
import math
import socket
import threading
import time
import traceback
import warnings
from pathlib import Path

from clinic_ui.access import Access, Client, SignInThrottle
from clinic_ui import care_pages, therapy_pages, updater, words
from controller.errors import ExoError, InputError

class UiError(ExoError):
    """The UI cannot start."""


def port_is_free(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        # as the web server itself binds: connections of a previous run in TIME_WAIT do not count
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


PATIENT_PATH = "/patient"  # the websocket path of the patient's screen


class ClinicUI:
    def __init__(self, server, host: str = "127.0.0.1", port: int = 8080, allowed_origins: tuple = ()):
        self.server = server
        self.host, self.port = host, int(port)
        self.allowed_origins = {o.rstrip("/").lower() for o in allowed_origins}
        self.access = Access()
        self.throttle = SignInThrottle()
        self._swivel_shown_for = None  # the patient whose accepted swivel fit the 3D view draws
        self.viser = None
        self.scene = None
        self.scenes: dict = {}  # side -> ArmScene (two on a two-arm device)
        self.loop: asyncio.AbstractEventLoop | None = None
        self._snap: dict = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.runner = None  # the protocol runner in progress, if any
        self.run_future = None
        self.last_result: dict | None = None
        self.reports_dir = Path(server.config.data_dir) / "reports"
        self.updates = 0  # updater frames, for the benchmark
        self._health = {"t_wall": None, "seq": None, "rate_hz": 0.0}
        self._patients: tuple = ()
        self._codes: tuple = ()
        self._estop_pending_until = 0.0
        self._device_t = 0.0
        self._urgent = threading.Event()  # a safety change: draw now, not at the next 30 Hz frame
        self._patients_t = 0.0

    # ------------------------------------------------------------------ life cycle
    @staticmethod
    def preload() -> None:
        """Import viser and the URDF stack in the calling thread, before the server starts. In
        the build thread, next to a simulation that keeps the GIL busy, each of the imports'
        thousands of file lookups waited for the GIL: start-up took 36-42 s instead of ~2 s."""
        for name in ("viser", "viser.extras", "yourdfpy", "clinic_ui.scene"):
            importlib.import_module(name)

    async def start(self) -> None:
        """Start the web server from inside the server's running asyncio loop. The build (viser,
        the URDF scene: most of a second) runs in a worker thread so that the server keeps
        beating the loop's watchdog meanwhile. (A busy port: `ui_factory` refuses it before the
        server starts, `_build` after viser binds, for a port lost in between.)"""
        self.loop = asyncio.get_running_loop()
        await asyncio.to_thread(self._build)
        self.server.listeners.append(self._on_snapshot)
        self._thread = threading.Thread(target=updater.run, args=(self,), name="ui-updater", daemon=True)
        self._thread.start()

    def _build(self) -> None:
        import viser

        ui = self

        class ClinicViser(viser.ViserServer):
            def request_share_url(self, verbose: bool = True):  # refused, server-side
                print("refused a client's request for a public share tunnel", flush=True)
                ui._call(ui.server.event, "ui_refused", action="share_url", reason="public share tunnels are disabled")
                return None

        self.viser = ClinicViser(host=self.host, port=self.port, label="EXO-UL7 clinic", verbose=False)
        if self.viser.get_port() != self.port:  # lost a race for the port
            self.viser.stop()
            raise UiError(f"port {self.port} on {self.host} is in use")
        self.viser.gui.configure_theme(control_width="large", show_share_button=False)
        from clinic_ui.scene import ArmScene

        placed = self.server.arm_placements()
        if len(placed) == 1:
            self.scenes = {placed[0][0]: ArmScene(self.server.arm)}
        else:  # both arms, each at its shoulder in the trunk frame
            self.scenes = {side: ArmScene(arm, name=f"arm_{side}", offset_m=offset, floor=i == 0)
                           for i, (side, arm, offset) in enumerate(placed)}
        self.scene = self.scenes[self.server.arm.side]  # the treated arm's (the swivel fit, one arm's targets)
        self.viser.on_client_connect(self._on_connect)
        self.viser.on_client_disconnect(self._on_disconnect)

    def stop(self) -> None:
        self._stop.set()
        self._urgent.set()
        if self._on_snapshot in self.server.listeners:
            self.server.listeners.remove(self._on_snapshot)
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.viser is not None:
            self.viser.stop()

    # ------------------------------------------------------------------ plumbing
    def _on_snapshot(self, snap: dict) -> None:
        """On the server's loop: keep it; wake the updater at once when the safety state changed."""
        codes = tuple(f["code"] for f in snap.get("status", {}).get("faults", ())) + (bool(snap.get("loop_error")),)
        self._snap = snap
        if codes != self._codes:
            self._codes = codes
            self._urgent.set()

    def _call(self, fn, *args, timeout: float = 30.0, **kwargs):
        """Run a facade call on the server's loop and return its result (exceptions re-raised)."""

        async def run():
            return fn(*args, **kwargs)

        return asyncio.run_coroutine_threadsafe(run(), self.loop).result(timeout)

    def _say(self, c: Client, text: str, error: bool = False) -> None:
        h = c.handles.get("message")
        if h is not None:
            h.content = ("**Refused:** " if error else "") + text

    def _guarded(self, c: Client, action: str, fn, view_only: bool = False):
        """A callback that runs only for a signed-in (and, unless ``view_only``, controlling)
        client; refusals are recorded, bad input is shown with its allowed range."""

        def cb(event):
            cid = event.client_id if event is not None else None
            allowed = (self.access.may_view if view_only else self.access.may_control)(cid, action)
            if not allowed or cid != c.client_id:
                who = self.access.clients.get(cid)
                print(f"ignored {action} from client {cid} ({'signed in as ' + who.user if who and who.user else 'not signed in'}"
                      f"{', not in control' if who and who.user else ''})", flush=True)
                self._call(self.server.event, "ui_ignored", action=action, client=cid)
                if c.signed_in:
                    self._say(c, f"{action}: only the controlling client may do this "
                                 f"({self.access.controller_name() or 'nobody'} controls the device)", error=True)
                return
            try:
                fn(event)
            except ExoError as e:  # bad input (InputError) names the field and its range
                self._say(c, html.escape(str(e)), error=True)
            except Exception as e:  # a bug: shown and logged, never a silent dead button
                traceback.print_exc()
                self._say(c, html.escape(f"{action} failed: {type(e).__name__}: {e} (details in the server log)"),
                          error=True)

        return cb

    def _choice(self, c: Client, handle, field: str) -> str:
        """A dropdown's value, only if the page offered it: viser takes any value a client sends,
        so a forged one (a mode that does not exist, a protocol file's path) is refused, logged
        and the dropdown set back to its first option."""
        value = handle.value
        if value in handle.options:
            return value
        shown = str(value)[:80]
        print(f"refused a value no page offered for {field} from client {c.client_id}: {shown!r}", flush=True)
        handle.value = handle.options[0]
        raise InputError(field, f"is {shown!r}, not one of the offered choices", ", ".join(handle.options))

    def _shown(self, c: Client, fn):
        """An on_update callback that shows a refusal instead of raising in viser's thread."""
        def cb(_=None):
            try:
                fn()
            except ExoError as e:
                self._say(c, html.escape(str(e)), error=True)
        return cb

    # ------------------------------------------------------------------ clients
    def _connection(self, client_id: int):
        """The page's websocket connection (viser keeps it in a private table), or None."""
        try:
            return self.viser._websock_server._live_connections.get(client_id)
        except AttributeError:  # a viser without it
            return None

    def _client_path(self, client_id: int) -> str:
        """The path the page's websocket asked for ("/" for the therapist's UI; the patient's
        screen connects to ``PATIENT_PATH``, see ``patient_url``)."""
        conn = self._connection(client_id)
        return conn.request.path.partition("?")[0] if conn is not None else "/"

    def patient_url(self) -> str:
        """The patient's screen: viser's page, its websocket on PATIENT_PATH (viser serves one
        page; its ``websocket`` search parameter names the socket)."""
        return f"http://{self.host}:{self.port}/?websocket=ws://{self.host}:{self.port}{PATIENT_PATH}"

    def _origin_refused(self, client_id: int) -> str | None:
        """Why a page may not connect, or None. A browser names the page's origin; only pages
        served by this server (its Host) and the configured origins are let in, so a foreign site
        or a file:// page (origin "null") cannot sign in, press E-STOP or watch. A client that
        names no origin is not a browser page (a script can claim any origin anyway)."""
        conn = self._connection(client_id)
        if conn is None:  # refused rather than unchecked
            return "the page's origin cannot be read (this viser keeps no connection table)"
        origin, host = conn.request.headers.get("Origin"), conn.request.headers.get("Host", "")
        if origin is None:
            return None
        o = origin.rstrip("/").lower()
        if o in (f"http://{host}".lower(), f"https://{host}".lower()) or o in self.allowed_origins:
            return None
        return f"origin {origin[:100]!r} is not this clinic's ({host[:100]!r}; others with --allow-origin)"

    def _client_address(self, client_id: int) -> str:
        conn = self._connection(client_id)
        return str(conn.remote_address[0]) if conn is not None and conn.remote_address else "unknown"

    def _close(self, client_id: int) -> None:
        conn, loop = self._connection(client_id), getattr(self.viser._websock_server, "_background_event_loop", None)
        if conn is not None and loop is not None:
            asyncio.run_coroutine_threadsafe(conn.close(1008, "origin not allowed"), loop)

    def _on_connect(self, client) -> None:
        refused = self._origin_refused(client.client_id)
        if refused is not None:
            print(f"refused a page: {refused}", flush=True)
            self._close(client.client_id)
            return
        c = self.access.connect(client.client_id)
        g = client.gui
        c.handles["client"] = client
        if self._client_path(client.client_id) == PATIENT_PATH:
            self._build_patient_screen(c)
            return
        c.handles["status"] = g.add_markdown("connecting ...", order=0)
        estop = g.add_button("E-STOP", color="red", icon=None, order=1, hint="Stops the device: zero torque, brakes on")
        estop.on_click(lambda event: self._estop(event))
        c.handles["message"] = g.add_markdown("", order=2)
        c.handles["banner"] = g.add_html("", order=2.5)  # the safety banner (fixed to the window's bottom)
        client.camera.position = (1.3, -1.1, 0.5)
        client.camera.look_at = (0.0, 0.35, -0.35)
        self._build_sign_in(c)

    def _build_patient_screen(self, c: Client) -> None:
        """Read-only: the current target, the cues, the arm and the targets in 3D; no controls."""
        client = c.handles["client"]
        client.gui.configure_theme(control_width="large", show_share_button=False, show_logo=False)
        c.handles["patient_screen"] = client.gui.add_html(words.patient_screen_html(None, None, False, None, False))
        self._attach_scenes(client)  # the patient sees its arm and the targets
        client.camera.position = (1.3, -1.1, 0.5)
        client.camera.look_at = (0.0, 0.35, -0.35)

    def _attach_scenes(self, client) -> None:
        for scene in self.scenes.values():
            scene.attach(client)

    def _detach_scenes(self, client_id: int) -> None:
        for scene in self.scenes.values():
            scene.detach(client_id)

    def show_targets(self, side: str, positions_m: list) -> None:
        """A protocol's targets on the arm they are for (the other arm's scene shows none)."""
        for s, scene in self.scenes.items():
            scene.show_targets(positions_m if s == side else [])

    def _on_disconnect(self, client) -> None:
        self.throttle.forget(client.client_id)
        self._detach_scenes(client.client_id)
        was_controller = self.access.disconnect(client.client_id)
        if was_controller:
            try:
                self._call(self.server.client_lost)
            except Exception:  # the server may be stopping
                pass

    def _estop(self, event) -> None:
        """Anyone may press it, signed in or not, as on the device. Every page says at once that
        it was pressed; the banner then says the device stopped when the loop reports it."""
        pending = words.pending_estop_html()
        self._estop_pending_until = time.monotonic() + 2.0  # the loop reports the stop well within this
        for c in list(self.access.clients.values()):
            h = c.handles.get("banner")
            if h is not None and not h.content:
                h.content = pending
        self._call(self.server.estop, f"ui client {event.client_id}")

    def _clear_pages(self, c: Client) -> None:
        for key in list(c.handles):
            if key in ("client", "status", "message", "banner"):
                continue
            try:
                with warnings.catch_warnings():  # a widget inside a removed folder is gone already
                    warnings.simplefilter("ignore", UserWarning)
                    c.handles[key].remove()
            except Exception:
                pass
            del c.handles[key]
        c.controls.clear()
        c.shown_controlling = None

    def _ctl(self, c: Client, handle):
        """Register an input or button that only the controlling client may use (disabled for
        watchers by the updater)."""
        c.controls.append(handle)
        handle.disabled = self.access.controller != c.client_id  # (the updater applies later changes)
        return handle

    def _on(self, c: Client, button, action: str, fn, view_only: bool = False) -> None:
        button.on_click(self._guarded(c, action, fn, view_only=view_only))
        if not view_only:
            self._ctl(c, button)

    # ------------------------------------------------------------------ sign in
    def _build_sign_in(self, c: Client) -> None:
        g = c.handles["client"].gui
        folder = g.add_folder("Sign in", order=3)
        with folder:
            user = g.add_text("Username", "")
            pw = g.add_text("Password", "")
            button = g.add_button("Sign in")
        c.handles.update(signin=folder, user=user, pw=pw)

        def sign_in(event):
            name, password = user.value.strip(), pw.value
            pw.value = ""
            source = self._client_address(c.client_id)
            wait = self.throttle.wait_s(c.client_id, source)
            if wait > 0:  # not even checked: a guesser waits longer after each wrong attempt
                self._say(c, f"too many wrong sign-ins from here: try again in {math.ceil(wait)} s", error=True)
                return
            try:
                # here, in viser's worker thread: the slow KDF must not hold up the server's loop
                role = self.server.store.verify_therapist(name, password)
            except InputError as e:
                self._say(c, html.escape(str(e)), error=True)
                return
            if role is None:  # (audited in the store, not in the patient's session recording)
                self.throttle.failed(c.client_id, source)
                self._say(c, "wrong username or password", error=True)
                return
            self.throttle.succeeded(c.client_id)
            controls = self.access.sign_in(c.client_id, name, role)
            self._call(self.server.event, "sign_in", user=name, role=role, controls=controls)
            self._clear_pages(c)
            self._build_pages(c)
            self._attach_scenes(c.handles["client"])  # the arm in 3D: signed-in pages only
            self._say(c, f"signed in as {html.escape(name)} ({role}); "
                         + ("you control the device" if controls else
                            f"watching: {html.escape(self.access.controller_name() or '')} controls the device"))

        button.on_click(sign_in)

    # ------------------------------------------------------------------ pages
    def _build_pages(self, c: Client) -> None:
        g = c.handles["client"].gui
        bar = g.add_folder("Session", order=3)
        with bar:
            c.handles["control_md"] = g.add_markdown("")
            take = g.add_button("Take control")
            ask = g.add_button("Ask for control")
            give = g.add_button("Release control")
            out = g.add_button("Sign out")
        c.handles.update(take=take, ask=ask, give=give)
        c.handles["session"] = bar  # last: the updater draws the control state once this is here

        def ask_control(event):
            holder = self.access.clients.get(self.access.controller) if self.access.controller is not None else None
            if holder is None:
                self._say(c, "nobody controls the device: Take control")
                return
            self._say(holder, f"{html.escape(c.user or '?')} asks for control of the device: Release control "
                              "in the Session folder to hand it over")
            self._call(self.server.event, "control_asked", user=c.user, holder=holder.user)
            self._say(c, f"asked {html.escape(holder.user or '?')} for control")

        def take_control(event):
            if not self.access.take_control(event.client_id):
                self._call(self.server.event, "ui_ignored", action="take_control", client=event.client_id)
                self._say(c, f"{html.escape(self.access.controller_name() or '')} controls the device; "
                             "they must release control first", error=True)
                return
            self._say(c, "you control the device")

        def release(event):
            self.access.release_control(event.client_id)
            self._say(c, "you released control; another signed-in client may take it")

        def sign_out(event):
            was = self.access.controller == event.client_id
            self.access.sign_out(event.client_id)
            if was:
                self._call(self.server.client_lost)
            self._detach_scenes(c.client_id)
            self._clear_pages(c)
            self._build_sign_in(c)
            self._say(c, "signed out")

        take.on_click(take_control)
        ask.on_click(lambda e: self.access.may_view(e.client_id, "ask_control") and ask_control(e))
        give.on_click(release)
        out.on_click(sign_out)
        tabs = g.add_tab_group(order=4)
        c.handles["tabs"] = tabs
        with tabs.add_tab("Patient"):
            care_pages.patient_page(self, c, g)
        with tabs.add_tab("Device"):
            care_pages.device_page(self, c, g)
        with tabs.add_tab("Mode"):
            therapy_pages.mode_page(self, c, g)
        with tabs.add_tab("Protocol"):
            therapy_pages.protocol_page(self, c, g)
        with tabs.add_tab("Fits"):
            therapy_pages.fits_page(self, c, g)
        with tabs.add_tab("Reports"):
            therapy_pages.reports_page(self, c, g)

    def _patient_ids(self) -> tuple:
        self._patients = tuple(p.id for p in self._call(self.server.patients))
        self._patients_t = time.monotonic()
        return self._patients

    def _refresh_patients(self, select: dict | None = None) -> None:
        """Every signed-in client's patient list from the store (patients added elsewhere too);
        a client's choice is kept."""
        before = self._patients
        ids = self._patient_ids()
        if ids == before and not select:
            return
        for c in list(self.access.clients.values()):
            h = c.handles.get("patient_pick")
            if h is None:
                continue
            value = (select or {}).get(c.client_id, h.value)
            h.options = ids or ("(none yet)",)
            if value in ids:
                h.value = value

    def _reset_and_wait(self, timeout_s: float = 2.0) -> bool:
        """Reset the faults and wait for the loop's answer (its ``reset`` event), then one more
        check (faults that wait for their cause are cleared by it when the cause is gone)."""
        last = self._last_reset_event()
        self._call(self.server.reset)
        deadline = time.monotonic() + timeout_s
        while self._last_reset_event() is last:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        time.sleep(0.1)
        return True

    def _last_reset_event(self):
        return next((e for e in reversed(self.server.events) if e.get("kind") == "reset"), None)

    def _protocol_done(self, fut) -> None:
        try:
            self.last_result = fut.result()
        except Exception as e:  # recorded, shown; the device is the loop's business
            self.last_result = {"status": "error", "error": str(e)}
