"""Who may do what in the clinic UI: pure bookkeeping, no viser.

viser accepts any websocket from any page's origin and has no notion of users, so every client
starts signed out. Signed out, a client may only press the e-stop (anyone may, as on the device
itself). A therapist or admin signs in with an account from the patient store (PBKDF2 hashes,
rate-limited attempts: ``server.storage.store``). Of the signed-in clients exactly one controls the
device at a time; the others watch. When the controlling client goes away, the device is put
in a safe hold (the caller does that when ``disconnect`` says so).
"""

from __future__ import annotations

from dataclasses import dataclass, field

ROLES = ("therapist", "admin")


@dataclass
class Client:
    client_id: int
    user: str | None = None
    role: str | None = None
    handles: dict = field(default_factory=dict)
    controls: list = field(default_factory=list)  # inputs and buttons only the controlling client may use
    shown_controlling: bool | None = None  # what the page shows now (the updater re-applies on a change)

    @property
    def signed_in(self) -> bool:
        return self.user is not None


class Access:
    def __init__(self):
        self.clients: dict[int, Client] = {}
        self.controller: int | None = None
        self.ignored: list[tuple[int, str]] = []  # (client, action) refused, for the log and tests

    def connect(self, client_id: int) -> Client:
        c = Client(client_id)
        self.clients[client_id] = c
        return c

    def sign_in(self, client_id: int, user: str, role: str) -> bool:
        """Record a verified sign-in; returns True when the client also takes control (nobody
        else had it)."""
        c = self.clients[client_id]
        c.user, c.role = user, role
        if self.controller is None:
            self.controller = client_id
            return True
        return False

    def sign_out(self, client_id: int) -> None:
        c = self.clients.get(client_id)
        if c is not None:
            c.user = c.role = None
        if self.controller == client_id:
            self.controller = None

    def take_control(self, client_id: int) -> bool:
        c = self.clients.get(client_id)
        if c is None or not c.signed_in or (self.controller is not None and self.controller != client_id):
            return False
        self.controller = client_id
        return True

    def release_control(self, client_id: int) -> None:
        if self.controller == client_id:
            self.controller = None

    def may_control(self, client_id: int | None, action: str) -> bool:
        """True if this client signed in and controls the device; otherwise the refusal is kept."""
        c = self.clients.get(client_id) if client_id is not None else None
        ok = c is not None and c.signed_in and self.controller == client_id
        if not ok:
            self.ignored.append((client_id, action))
        return ok

    def may_view(self, client_id: int | None, action: str) -> bool:
        c = self.clients.get(client_id) if client_id is not None else None
        ok = c is not None and c.signed_in
        if not ok:
            self.ignored.append((client_id, action))
        return ok

    def disconnect(self, client_id: int) -> bool:
        """Forget the client; True if it was the controlling one (the device must hold)."""
        was = self.controller == client_id
        if was:
            self.controller = None
        self.clients.pop(client_id, None)
        return was

    def controller_name(self) -> str | None:
        c = self.clients.get(self.controller) if self.controller is not None else None
        return c.user if c else None
