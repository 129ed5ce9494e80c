"""Who may do what in the clinic UI: pure bookkeeping, no viser.

viser accepts any websocket from any page's origin and has no notion of users, so every client
starts signed out. Signed out, a client may only press the e-stop (anyone may, as on the device
itself). A therapist or admin signs in with an account from the patient store (PBKDF2 hashes:
``server.storage.store``); wrong attempts slow down the connection and the source address they
come from (``SignInThrottle``), never the account, so that a stranger cannot lock a therapist out. Of the signed-in clients exactly one controls the
device at a time; the others watch. When the controlling client goes away, the device is put
in a safe hold (the caller does that when ``disconnect`` says so).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

ROLES = ("therapist", "admin")


class SignInThrottle:
    """A growing delay after wrong sign-ins, per connection and per source address: the n-th
    failure of a connection makes it wait ``CONNECTION_BASE_S`` x 2^(n-1) (at most
    ``MAX_DELAY_S``) before its next attempt is even checked; a source gets ``SOURCE_FREE``
    failures in ``SOURCE_WINDOW_S`` before it waits the same way (all connections from it)."""

    CONNECTION_BASE_S = 0.5
    SOURCE_FREE = 5
    SOURCE_WINDOW_S = 600.0
    MAX_DELAY_S = 60.0

    def __init__(self, clock=time.monotonic):
        self.clock = clock
        self.connections: dict[int, tuple[int, float]] = {}  # id -> (failures, next allowed time)
        self.sources: dict[str, list[float]] = {}  # address -> failure times in the window

    def wait_s(self, connection: int, source: str) -> float:
        """Seconds before this connection may try again (0: now)."""
        now = self.clock()
        _, allowed = self.connections.get(connection, (0, now))
        times = [t for t in self.sources.get(source, []) if now - t < self.SOURCE_WINDOW_S]
        extra = len(times) - self.SOURCE_FREE
        source_allowed = times[-1] + min(self.MAX_DELAY_S, self.CONNECTION_BASE_S * 2 ** extra) if extra >= 0 else now
        return max(0.0, allowed - now, source_allowed - now)

    def failed(self, connection: int, source: str) -> None:
        now = self.clock()
        n, _ = self.connections.get(connection, (0, now))
        self.connections[connection] = (n + 1, now + min(self.MAX_DELAY_S, self.CONNECTION_BASE_S * 2 ** n))
        times = [t for t in self.sources.get(source, []) if now - t < self.SOURCE_WINDOW_S]
        self.sources[source] = times[-100:] + [now]

    def succeeded(self, connection: int) -> None:
        self.connections.pop(connection, None)

    def forget(self, connection: int) -> None:
        self.connections.pop(connection, None)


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
