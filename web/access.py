"""Who may drive the page: one client holds control; the others watch.

On loopback the first client to connect controls. Off loopback a client must type the token
printed at start into its own Token field and press Take control; until then nobody drives.
GUI callbacks of a client without control are refused (counted, and said in the status line).
"""

from __future__ import annotations

import secrets
import threading
import warnings
from collections.abc import Callable
from typing import Any

import viser

LOOPBACK = ("127.0.0.1", "localhost", "::1")


class Access:
    """Control of the page: the token, each client's Token field, the controlling client.

    Args:
        host, port: where the page is served (off loopback control needs the token).
        notice: called with a line for the status line (a refused command, a wrong token).

    Attributes:
        token: what a client must show off loopback (None on loopback).
        controller: the client id that drives the master (None: nobody; the watchdog holds).
        refused: GUI commands refused from clients without control (and wrong tokens).
    """

    def __init__(self, host: str, port: int, notice: Callable[[str], None]) -> None:
        self.token: str | None = None
        if host not in LOOPBACK:
            self.token = secrets.token_urlsafe(9)
            warnings.warn(
                f"serving on {host}: anyone who can reach port {port} "
                "can watch; control needs the token printed at start",
                stacklevel=3,
            )
        self._notice = notice
        self._token_fields: dict[int, Any] = {}
        self.lock = threading.Lock()
        self.controller: int | None = None
        self.refused = 0

    def controls(self, client: Any) -> bool:
        """Whether `client` (a viser client, or None for the server itself) may command."""
        if client is None:
            return True
        with self.lock:
            return client.client_id == self.controller

    def guard(self, handler: Callable[[Any], None]) -> Callable[[Any], None]:
        """A GUI callback that runs only for the client holding control (watchers are refused,
        told so in the status line)."""

        def guarded(event: Any) -> None:
            client = getattr(event, "client", None)
            if client is not None and not self.controls(client):
                self.refused += 1
                self._notice(
                    f"refused a command from client {client.client_id}: it does not hold "
                    "control (press Take control)"
                )
                return
            handler(event)

        return guarded

    def take_control(self, event: viser.GuiEvent[Any]) -> None:
        """The Take control button: control for the client (off loopback: with the token)."""
        client = event.client
        if client is None:
            return
        if self.token is not None:
            field = self._token_fields.get(client.client_id)
            if field is None or not secrets.compare_digest(field.value, self.token):
                self.refused += 1
                self._notice(f"client {client.client_id}: wrong or missing token")
                return
        with self.lock:
            self.controller = client.client_id

    def connect(self, client: viser.ClientHandle) -> None:
        """A new client: its own Token field off loopback, else control when nobody has it."""
        if self.token is not None:
            # Its own field: what one client types is not shown to the others.
            self._token_fields[client.client_id] = client.gui.add_text("Token", "")
            return
        with self.lock:
            if self.controller is None:
                self.controller = client.client_id  # the first client controls

    def disconnect(self, client: viser.ClientHandle) -> None:
        """A client left: control goes with it (the watchdog then holds the slave)."""
        self._token_fields.pop(client.client_id, None)
        with self.lock:
            if self.controller == client.client_id:
                self.controller = None
