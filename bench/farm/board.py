"""A board that already runs on a farm place: reached over the place's exported endpoints, reset through the
protocol.

    PlaceBoard(kind="twin", place="worker-a-twin-1", host="worker-a",
               serial={"url": "socket://127.0.0.1:47010", "baudrate": 921600},
               can={"interface": "socketcand", "channel": "can0", "host": "127.0.0.1", "port": 47011})

start() connects to the serial endpoint, sends the protocol's `reset` command and waits for the board's hello
frame (the firmware reboots: app state and parameters back to their defaults, as a fresh process would be), so
every scenario starts from the same state whoever used the place before; that connection is then handed to the
replay's first serial session (open_link), so the board sees one client, not a reconnect. reset() (the runner's retry after a
hang or crash) does the same again. stop() only forgets the endpoints: the board belongs to its host (a worker
agent, or a bench unit) and stays up for the next client. A board whose endpoint refuses connections raises
BoardCrashed, which the farm runner turns into "place lost" when the coordinator agrees.
"""

from __future__ import annotations

import socket
import time
from typing import Any
from urllib.parse import urlsplit

from bench.boards.base import Board, BoardCrashed, BoardTimeout
from bench.transport import parse_can_spec, parse_serial_spec
from protocols.spec import LINK_KINDS


class PlaceBoard(Board):
    def __init__(self, *, kind: str, place: str, host: str = "", serial: dict[str, Any] | None = None,
                 can: dict[str, Any] | None = None, reset_timeout: float = 10.0, **kwargs: Any):
        kwargs.setdefault("name", f"{kind}@{place}")
        super().__init__(**kwargs)
        self.kind = kind
        self.place = place
        self.host = host
        self._serial = parse_serial_spec(serial) if serial else None
        self._can = parse_can_spec(can) if can else None
        self.links_offered = tuple(k for k, v in zip(LINK_KINDS, (self._serial, self._can)) if v)
        self.reset_timeout = reset_timeout
        self.settle_s = 0.3
        self._handover: Any = None
        self._up = False
        self._notes: list[str] = []
        self.hello: dict[str, Any] | None = None

    def _note(self, text: str) -> None:
        self._notes.append(f"[farm {time.strftime('%H:%M:%S')}] {text}")
        del self._notes[:-40]

    def _probe(self, url: str) -> None:
        u = urlsplit(url)
        if u.scheme not in ("socket", "rfc2217") or not u.hostname or not u.port:
            return
        try:
            socket.create_connection((u.hostname, u.port), timeout=3.0).close()
        except OSError as exc:
            self._note(f"{url}: {exc}")
            raise BoardCrashed(f"{self.name}: place {self.place} on {self.host}: {url} refuses connections "
                               f"({exc})", self.last_output()) from None

    def _protocol_reset(self) -> None:
        from bench.capture import Capture
        from bench.replay import SerialChannel, Session
        link = Board.open_link(self, "serial")
        sess = Session(SerialChannel(link, Capture()), self)
        try:
            n = len(sess.capture.hello)
            sess.command("reset")
            deadline = time.monotonic() + self.reset_timeout
            while len(sess.capture.hello) <= n:
                if time.monotonic() > deadline:
                    raise BoardTimeout(f"{self.name}: no hello within {self.reset_timeout} s after reset",
                                       self.last_output())
                sess.poll(0.05)
            self.hello = dict(sess.capture.hello[-1])
            self._note(f"reset: hello {self.hello}")
        except BaseException:
            link.close()
            raise
        # The connection stays open and is handed to the replay's first serial session (open_link): a twin treats
        # "new client" plus "old client hung up" in one poll turn badly (it may drop the new client).
        self._handover = link

    def open_link(self, kind: str, **kwargs: Any) -> Any:
        if kind == "serial" and self._handover is not None and not kwargs:
            link, self._handover = self._handover, None
            return link
        return super().open_link(kind, **kwargs)

    def _drop_handover(self) -> None:
        if self._handover is not None:
            try:
                self._handover.close()
            except Exception:
                pass
            self._handover = None

    def reset(self) -> None:
        """After a hang or crash: a new connection and protocol reset. The failed session just closed its link;
        give the board a few poll turns to see that before connecting again (see _protocol_reset)."""
        self.stop()
        self.restarts += 1
        time.sleep(self.settle_s)
        self.start()

    def start(self) -> None:
        self.serial_spec, self.can_spec = self._serial, self._can
        self._up = True
        self._started_at = time.monotonic()
        try:
            for spec in (self._serial, self._can):
                url = getattr(spec, "url", None)
                if url:
                    self._probe(url)
            if self._can is not None:
                cfg = self._can.config
                if cfg.get("interface") == "socketcand":
                    self._probe(f"socket://{cfg.get('host')}:{cfg.get('port')}")
            if self._serial is not None:
                self._protocol_reset()
        except BaseException:
            self._up = False
            raise

    def stop(self) -> None:
        self._drop_handover()
        self._up = False

    def is_alive(self) -> bool:
        return self._up

    def last_output(self, n: int = 40) -> str:
        return "\n".join(self._notes[-n:])

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d.update(place=self.place, host=self.host)
        return d
