"""A labgrid coordinator session for the bench: places, their resources, acquire / release, endpoints.

    with FarmClient("127.0.0.1:20408") as farm:
        farm.places()                    # {name: PlaceView(name, tags, acquired, matches, ...)}
        farm.ready("worker-a-twin-1")    # None when every match has a present, available, free resource
        farm.acquire("worker-a-twin-1")  # PlaceBusy when another client holds it (labgrid's lock)
        farm.endpoints("worker-a-twin-1")  # Endpoints(serial={url, baudrate}, can={interface: socketcand, ...})
        farm.lost("worker-a-twin-1")     # why an acquired place is gone (exporter disconnected, resource gone)
        farm.release("worker-a-twin-1")

labgrid's ClientSession (grpc.aio) runs on an event loop in a daemon thread; every public method hands its work
to that loop and waits, so the session's view of places and resources is only touched by its own thread. The
requests are labgrid's own (AddPlace, AcquirePlace, ...), the same as `labgrid-client` sends, followed by a sync
with the coordinator so the local view includes the effect. The client identifies itself like labgrid-client,
as "host/user" (LG_HOSTNAME / LG_USERNAME override), which is what `labgrid-client who` shows.
Open one FarmClient per process: grpc shares the connection between channels to the same address, and the
coordinator refuses a second session on one connection ("Could not connect to coordinator").
"""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from common.errors import DeviceError, UserError

DEFAULT_PORT = 20408
CAN_RESOURCE = "can"          # the NetworkService that is a socketcand server
SERIAL_RESOURCE = "serial"    # preferred NetworkSerialPort name when a place has several


class FarmError(DeviceError):
    """The coordinator refused a request or went away."""


class FarmConnectError(UserError):
    """The coordinator cannot be reached at the given address (nothing was started)."""


class PlaceBusy(FarmError):
    """The place is acquired (or reserved) by another client: labgrid's lock."""


@dataclass
class PlaceView:
    name: str
    tags: dict[str, str]
    acquired: str | None
    reservation: str | None
    matches: list[str]
    acquired_resources: list[tuple[str, ...]]
    comment: str = ""


@dataclass
class ResourceView:
    path: tuple[str, str, str, str]    # exporter, group, cls, name
    args: dict[str, Any]
    extra: dict[str, Any]
    avail: bool
    acquired: str | None

    @property
    def exporter(self) -> str:
        return self.path[0]

    @property
    def cls(self) -> str:
        return self.path[2]

    @property
    def name(self) -> str:
        return self.path[3]


@dataclass
class Endpoints:
    """What the bench needs of an acquired place: its links as bench.transport specs, and where it is."""
    place: str
    host: str                        # the exporter (labgrid's name for the host that exports the resources)
    serial: dict[str, Any] | None = None
    can: dict[str, Any] | None = None
    resources: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"place": self.place, "host": self.host, "serial": self.serial, "can": self.can,
                "resources": list(self.resources)}


def normalise_address(address: str) -> str:
    a = str(address).strip()
    if not a or a.startswith(":") or " " in a:
        raise FarmConnectError(f"--labgrid {address!r}: expected a coordinator address HOST[:PORT]")
    host, sep, port = a.rpartition(":")
    if sep and host and not port.isdigit():
        raise FarmConnectError(f"--labgrid {address!r}: port {port!r} is not a number")
    return a if sep and host else f"{a}:{DEFAULT_PORT}"


class FarmClient:
    """One coordinator session (see the module docstring). Closing it never releases places by itself: the caller
    releases what it acquired (hil.farm does, also on SIGTERM and on errors)."""

    def __init__(self, address: str, *, connect_timeout: float = 30.0):
        self.address = normalise_address(address)
        import labgrid.remote.client  # noqa: F401  (grpc and labgrid take seconds to import: not the connect's time)
        self.loop = asyncio.new_event_loop()
        self._session: Any = None
        self._error: BaseException | None = None
        started = threading.Event()
        self._thread = threading.Thread(target=self._main, args=(started,), name="labgrid-session", daemon=True)
        self._thread.start()
        if not started.wait(connect_timeout):
            self._stop_loop()
            raise FarmConnectError(f"labgrid coordinator {self.address}: no answer within {connect_timeout:.0f} s "
                                   "(is labgrid-coordinator running there?)")
        if self._error is not None:
            self._stop_loop()
            raise FarmConnectError(f"labgrid coordinator {self.address}: cannot connect: {self._error}")

    # ---------------------------------------------------------------------------------------------- plumbing
    def _main(self, started: threading.Event) -> None:
        asyncio.set_event_loop(self.loop)
        try:
            import logging
            from labgrid.remote.client import ClientSession
            logging.getLogger().setLevel(logging.CRITICAL)   # the session logs a lost coordinator as ERROR

            async def connect() -> Any:
                s = ClientSession(self.address, self.loop)
                await s.start()
                return s
            self._session = self.loop.run_until_complete(connect())
        except BaseException as exc:  # noqa: BLE001 - reported to the constructor
            self._error = exc
            started.set()
            return
        started.set()
        self.loop.run_forever()

    def _stop_loop(self) -> None:
        if self.loop.is_running():
            self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5.0)

    def _call(self, coro_fn: Callable[[], Any], timeout: float = 20.0) -> Any:
        if self._session is None or self._session.stopping.is_set():
            raise FarmError(f"labgrid coordinator {self.address}: session lost")

        async def run() -> Any:
            return await coro_fn()
        fut = asyncio.run_coroutine_threadsafe(run(), self.loop)
        try:
            return fut.result(timeout)
        except TimeoutError:
            fut.cancel()
            raise FarmError(f"labgrid coordinator {self.address}: no answer within {timeout:.0f} s") from None

    def _sync_view(self, fn: Callable[[Any], Any]) -> Any:
        async def run() -> Any:
            return fn(self._session)
        return self._call(run)

    async def _rpc(self, name: str, request: Any) -> Any:
        import grpc
        try:
            resp = await getattr(self._session.stub, name)(request)
        except grpc.aio.AioRpcError as exc:
            code = exc.code()
            msg = f"labgrid {name}: {exc.details()}"
            if code in (grpc.StatusCode.FAILED_PRECONDITION, grpc.StatusCode.PERMISSION_DENIED) and \
                    name == "AcquirePlace":
                raise PlaceBusy(msg) from None
            raise FarmError(msg) from None
        await self._session.sync_with_coordinator()
        return resp

    def close(self) -> None:
        if self._session is not None and not self.loop.is_closed():
            try:
                async def stop() -> None:
                    await self._session.stop()
                    await self._session.close()
                fut = asyncio.run_coroutine_threadsafe(stop(), self.loop)
                fut.result(5.0)
            except Exception:
                pass
        self._stop_loop()

    def __enter__(self) -> "FarmClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._session is not None and not self._session.stopping.is_set()

    @property
    def identity(self) -> str:
        """How the coordinator names this client in `acquired` ("host/user")."""
        return self._sync_view(lambda s: f"{s.gethostname()}/{s.getuser()}")

    # ---------------------------------------------------------------------------------------------- views
    @staticmethod
    def _place_view(p: Any) -> PlaceView:
        return PlaceView(name=p.name, tags=dict(p.tags), acquired=p.acquired, reservation=p.reservation,
                         matches=[repr(m) for m in p.matches],
                         acquired_resources=[tuple(r) for r in p.acquired_resources], comment=p.comment or "")

    def places(self) -> dict[str, PlaceView]:
        return self._sync_view(lambda s: {n: self._place_view(p) for n, p in s.places.items()})

    @staticmethod
    def _resources(s: Any) -> list[ResourceView]:
        out = []
        for exp, groups in s.resources.items():
            for grp, group in groups.items():
                for name, entry in group.items():
                    if not entry.data or "cls" not in entry.data:   # deleted (exporter gone)
                        continue
                    out.append(ResourceView((exp, grp, entry.cls, name), dict(entry.args), dict(entry.extra),
                                            bool(entry.data.get("avail")), entry.data.get("acquired")))
        return out

    def resources(self) -> list[ResourceView]:
        return self._sync_view(self._resources)

    def place_resources(self, name: str) -> list[ResourceView]:
        """The present resources the place's matches select (what an acquire would lock)."""
        def fn(s: Any) -> list[ResourceView]:
            p = s.places.get(name)
            return [] if p is None else [r for r in self._resources(s) if p.hasmatch(r.path)]
        return self._sync_view(fn)

    def ready(self, name: str) -> str | None:
        """None if the place can be acquired and used now; else why not (acquired, reserved, a match without a
        present and available resource, a resource held by another place)."""
        def fn(s: Any) -> str | None:
            p = s.places.get(name)
            if p is None:
                return f"place {name} does not exist"
            if p.acquired:
                return f"acquired by {p.acquired}"
            if p.reservation:
                return f"reserved ({p.reservation})"
            res = self._resources(s)
            if not p.matches:
                return "place has no resource matches"
            for m in p.matches:
                hits = [r for r in res if m.ismatch(r.path)]
                if not hits:
                    return f"no resource matches {m!r} (exporter offline?)"
                for r in hits:
                    if not r.avail:
                        return f"resource {'/'.join(r.path)} not available"
                    if r.acquired:
                        return f"resource {'/'.join(r.path)} held by place {r.acquired}"
            return None
        return self._sync_view(fn)

    # ---------------------------------------------------------------------------------------------- locking
    def acquire(self, name: str) -> float:
        """Acquire the place (seconds taken). PlaceBusy when another client has it or it is reserved; the coordinator
        also refuses a place whose resources another place holds."""
        from labgrid.remote.generated import labgrid_coordinator_pb2 as pb
        t0 = time.monotonic()
        self._call(lambda: self._rpc("AcquirePlace", pb.AcquirePlaceRequest(placename=name)))
        return time.monotonic() - t0

    def release(self, name: str) -> float:
        from labgrid.remote.generated import labgrid_coordinator_pb2 as pb
        t0 = time.monotonic()
        self._call(lambda: self._rpc("ReleasePlace", pb.ReleasePlaceRequest(placename=name)))
        return time.monotonic() - t0

    def release_mine(self, names: list[str] | None = None) -> list[str]:
        """Release the places acquired under this client's identity (all, or those named): the clean-up after a
        run that was killed with SIGKILL. Returns the names released."""
        me = self.identity
        done = []
        for n, p in sorted(self.places().items()):
            if p.acquired == me and (names is None or n in names):
                self.release(n)
                done.append(n)
        return done

    # ---------------------------------------------------------------------------------------------- endpoints
    def lost(self, name: str) -> str | None:
        """For a place this client acquired: None while every acquired resource is present and available, else
        what went wrong (the exporter disconnected, the resource vanished or became unavailable)."""
        def fn(s: Any) -> str | None:
            p = s.places.get(name)
            if p is None:
                return f"place {name} was deleted"
            if not p.acquired:
                return f"place {name} was released by someone else"
            for path in p.acquired_resources:
                exp, grp, _cls, rname = path
                entry = s.resources.get(exp, {}).get(grp, {}).get(rname)
                if entry is None or not entry.data or "cls" not in entry.data:
                    return f"resource {'/'.join(path)} is gone (exporter {exp} disconnected?)"
                if not entry.data.get("avail"):
                    return f"resource {'/'.join(path)} is no longer available"
            return None
        return self._sync_view(fn)

    def endpoints(self, name: str, timeout: float = 10.0) -> Endpoints:
        """The links of an acquired place. A USB serial port gets its ser2net port only once acquired, so this
        waits (up to timeout) until every acquired resource is available and has its port."""
        deadline = time.monotonic() + timeout
        while True:
            why, ep = self._sync_view(lambda s: _endpoints(s, name))
            if why is None:
                return ep
            if time.monotonic() > deadline:
                raise FarmError(f"place {name}: {why}")
            time.sleep(0.1)

    # ---------------------------------------------------------------------------------------------- admin
    def ensure_place(self, name: str, matches: list[str], tags: dict[str, str], comment: str = "") -> list[str]:
        """Create the place if missing, add missing matches, set tags (labgrid-client create / add-match /
        set-tags); idempotent. Returns what it changed."""
        from labgrid.remote.generated import labgrid_coordinator_pb2 as pb
        changed = []
        have = self.places().get(name)
        if have is None:
            self._call(lambda: self._rpc("AddPlace", pb.AddPlaceRequest(name=name)))
            changed.append("created")
            have = self.places()[name]
        for m in matches:
            if m not in have.matches:
                self._call(lambda m=m: self._rpc("AddPlaceMatch", pb.AddPlaceMatchRequest(placename=name,
                                                                                          pattern=m)))
                changed.append(f"match {m}")
        if dict(tags) != have.tags:
            self._call(lambda: self._rpc("SetPlaceTags", pb.SetPlaceTagsRequest(placename=name, tags=dict(tags))))
            changed.append("tags " + ",".join(f"{k}={v}" for k, v in sorted(tags.items())))
        if comment and comment != have.comment:
            self._call(lambda: self._rpc("SetPlaceComment", pb.SetPlaceCommentRequest(placename=name,
                                                                                      comment=comment)))
            changed.append("comment")
        return changed


def _endpoints(s: Any, name: str) -> tuple[str | None, Endpoints | None]:
    p = s.places.get(name)
    if p is None:
        return f"place {name} does not exist", None
    if not p.acquired:
        return f"place {name} is not acquired", None
    serials, cans, paths, exporters = [], [], [], set()
    for path in p.acquired_resources:
        exp, grp, cls, rname = path
        entry = s.resources.get(exp, {}).get(grp, {}).get(rname)
        if entry is None or not entry.data or "cls" not in entry.data:
            return f"resource {'/'.join(path)} is gone (exporter {exp} disconnected?)", None
        if not entry.data.get("avail"):
            return f"resource {'/'.join(path)} is not available yet", None
        match = p.getmatch(path)
        alias = match.rename if match is not None and match.rename else rname
        paths.append("/".join(path))
        exporters.add(exp)
        if cls == "NetworkSerialPort":
            if not entry.args.get("port"):
                return f"resource {'/'.join(path)} has no port yet (ser2net starting)", None
            serials.append((alias, entry))
        elif cls == "NetworkService" and alias == CAN_RESOURCE:
            cans.append((alias, entry))
    ep = Endpoints(place=name, host=",".join(sorted(exporters)), resources=paths)
    if serials:
        if len(serials) > 1:
            named = [e for a, e in serials if a == SERIAL_RESOURCE]
            if len(named) != 1:
                return (f"place {name} has {len(serials)} NetworkSerialPorts and none (or several) named "
                        f"'{SERIAL_RESOURCE}'"), None
            serials = [(SERIAL_RESOURCE, named[0])]
        ep.serial = _serial_spec(serials[0][1])
    if cans:
        ep.can = _can_spec(cans[0][1], p.tags.get("can_bus", "can0"))
    if ep.serial is None and ep.can is None:
        return f"place {name} has neither a NetworkSerialPort nor a NetworkService named '{CAN_RESOURCE}'", None
    return None, ep


def _host_port(entry: Any, cls: str, host_key: str) -> tuple[str, int]:
    """host:port to connect to, through labgrid's proxy manager: an isolated exporter (or LG_PROXY) gets an SSH
    forward, as every labgrid driver does."""
    from labgrid.factory import target_factory
    from labgrid.util.proxy import proxymanager
    args = dict(entry.args)
    res = target_factory.resources[cls](None, None, **args)
    res.extra = dict(entry.extra)
    if host_key != "host":      # NetworkService calls it address
        res.host = args[host_key]
    host, port = proxymanager.get_host_and_port(res)
    return str(host), int(port)


def _serial_spec(entry: Any) -> dict[str, Any]:
    host, port = _host_port(entry, "NetworkSerialPort", "host")
    scheme = "rfc2217" if str(entry.args.get("protocol", "rfc2217")) == "rfc2217" else "socket"
    return {"url": f"{scheme}://{host}:{port}", "baudrate": int(entry.args.get("speed") or 921600)}


def _can_spec(entry: Any, bus: str) -> dict[str, Any]:
    host, port = _host_port(entry, "NetworkService", "address")
    return {"interface": "socketcand", "channel": bus, "host": host, "port": port, "tcp_tune": True}
