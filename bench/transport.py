"""Links to a board: serial over any pyserial URL, CAN over any python-can interface.

Serial (`SerialLink`)
    Opened with `serial.serial_for_url`, so a device path (`/dev/ttyUSB0`, `/dev/pts/7`), `socket://HOST:PORT`,
    `rfc2217://HOST:PORT`, `loop://` ... all work. Reads never block longer than the timeout asked for; writes block
    at most `write_timeout` seconds and then raise `LinkTimeout` (a board that stops reading is a hung board).
    Every byte received (and, if asked, sent) can be teed to a raw log file (see bench.capture).

CAN (`CanLink`)
    Opened with `can.Bus(**config)`; the config is built exactly the way python-can builds its own: the given keys
    (interface, channel, bitrate, host, port, ...) override a python-can config file section (`config_file` +
    `context`, INI format as `~/.canrc` / `can.ini`), which overrides python-can's default files and `CAN_*`
    environment variables. So `socketcand`, `socketcan`, `slcan`, `pcan`, `kvaser`, `gs_usb`, `virtual` ... are all
    selected the same way.

Specs on the command line (`parse_serial_spec`, `parse_can_spec`):
    serial:  a pyserial URL or device path, optionally `@BAUD`:  `/dev/ttyUSB0@921600`, `socket://127.0.0.1:5000`
    can:     `INTERFACE:CHANNEL[,key=value...]`, e.g. `socketcand:can0,host=127.0.0.1,port=29536`,
             `socketcan:can0,bitrate=1000000`, `slcan:/dev/ttyACM0,bitrate=1000000`, `virtual:bench`,
             or `@FILE[#CONTEXT]` to take everything from a python-can config file (section CONTEXT, default
             `default`).
Both kinds also come from a bench config file (bench.boards.hardware) as mappings with the same keys.

CAN options on the command line (`add_can_bus_arguments`, `can_spec_from_args`) are python-can's own
(`can.cli.add_bus_arguments`: `-i/--interface`, `-c/--channel`, `-b/--bitrate`, `--fd`, `--data-bitrate`,
`--timing`, `--bus-kwargs`), plus `--can-config FILE[#CONTEXT]` for a python-can config file; `--can SPEC` is the
same in one string.
"""

from __future__ import annotations

import argparse
import logging
import os
import select
import time
from dataclasses import dataclass, field
from typing import Any, BinaryIO, Iterable, Mapping

import can
import can.cli
import serial

from common.errors import DeviceError, UserError

logger = logging.getLogger(__name__)

DEFAULT_BAUD = 921600

# python-can's socketcand client warns on every partial TCP read (normal under load); keep the log readable.
logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)


class LinkError(DeviceError):
    """A link cannot be opened or used; the message names the link."""


class LinkTimeout(LinkError):
    """A write or an expected read did not complete in time (the other side is hung or gone)."""


# ------------------------------------------------------------------------------------------------ specs

@dataclass
class SerialSpec:
    url: str
    baudrate: int = DEFAULT_BAUD
    options: dict[str, Any] = field(default_factory=dict)  # extra pyserial keyword arguments (rtscts, ...)

    def describe(self) -> str:
        return f"serial {self.url} @ {self.baudrate}"

    def to_dict(self) -> dict[str, Any]:
        return {"url": self.url, "baudrate": self.baudrate, **self.options}


@dataclass
class CanSpec:
    """Keyword arguments for can.Bus plus an optional python-can config file section."""

    config: dict[str, Any] = field(default_factory=dict)  # interface, channel, bitrate, host, port, ...
    config_file: str | None = None
    context: str | None = None

    def resolved(self) -> dict[str, Any]:
        """The final can.Bus keyword arguments (given keys > config file section > python-can defaults/env)."""
        if self.config_file is not None and not os.path.exists(self.config_file):
            raise LinkError(f"CAN config file {self.config_file!r} does not exist")
        try:
            cfg = dict(can.util.load_config(path=self.config_file, config=dict(self.config), context=self.context))
        except (can.CanInterfaceNotImplementedError, ValueError, KeyError) as exc:
            raise LinkError(f"CAN configuration {self.describe()}: {exc}") from exc
        if not cfg.get("interface"):
            raise LinkError(f"CAN configuration {self.describe()} names no interface "
                            "(give interface=..., or a config file section with `interface =`)")
        return cfg

    def describe(self) -> str:
        parts = [f"{k}={v}" for k, v in self.config.items()]
        if self.config_file:
            parts.append(f"file={self.config_file}" + (f"#{self.context}" if self.context else ""))
        return "can " + ",".join(parts)

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.config)
        if self.config_file:
            d["config_file"] = self.config_file
        if self.context:
            d["context"] = self.context
        return d


def _coerce(value: str) -> Any:
    for conv in (int, float):
        try:
            return conv(value)
        except ValueError:
            pass
    low = value.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    return value


def parse_serial_spec(spec: str | Mapping[str, Any], baudrate: int | None = None) -> SerialSpec:
    """`URL[@BAUD]` or a mapping {url, baudrate, ...pyserial options}."""
    if isinstance(spec, Mapping):
        d = dict(spec)
        if "url" not in d:
            raise LinkError(f"serial link {d!r}: missing key 'url' (a device path or pyserial URL)")
        url = str(d.pop("url"))
        baud = int(d.pop("baudrate", d.pop("baud", baudrate or DEFAULT_BAUD)))
        return SerialSpec(url, baud, d)
    text = str(spec).strip()
    if not text:
        raise LinkError("empty serial port spec (expected a device path or a pyserial URL such as socket://HOST:PORT)")
    baud = baudrate or DEFAULT_BAUD
    head, sep, tail = text.rpartition("@")
    if sep and tail.isdigit() and head:
        text, baud = head, int(tail)
    return SerialSpec(text, baud)


def parse_can_spec(spec: str | Mapping[str, Any]) -> CanSpec:
    """`INTERFACE:CHANNEL[,k=v...]`, `@FILE[#CONTEXT]`, or a mapping (keys config_file/context are special)."""
    if isinstance(spec, Mapping):
        d = dict(spec)
        cfile = d.pop("config_file", None)
        ctx = d.pop("context", None)
        return CanSpec(d, os.path.expanduser(cfile) if cfile else None, ctx)
    text = str(spec).strip()
    if text.startswith("@"):
        path, _, ctx = text[1:].partition("#")
        return CanSpec({}, os.path.expanduser(path), ctx or None)
    head, *rest = text.split(",")
    iface, sep, channel = head.partition(":")
    if not iface:
        raise LinkError(f"CAN spec {spec!r}: expected INTERFACE:CHANNEL[,key=value...] "
                        "(e.g. socketcand:can0,host=127.0.0.1,port=29536) or @CONFIGFILE[#CONTEXT]")
    cfg: dict[str, Any] = {"interface": iface}
    if sep:
        cfg["channel"] = channel
    for item in rest:
        k, eq, v = item.partition("=")
        if not eq or not k:
            raise LinkError(f"CAN spec {spec!r}: option {item!r} is not key=value")
        cfg[k.strip()] = _coerce(v.strip())
    return CanSpec(cfg)


# python-can's bus options, as parsed by can.cli.add_bus_arguments (absent from the namespace when not given).
_CAN_BUS_DESTS = ("interface", "channel", "bitrate", "fd", "data_bitrate", "timing")


def add_can_bus_arguments(parser: argparse.ArgumentParser, *, compact: bool = True) -> None:
    """python-can's bus options on a command (any of them selects the CAN link), plus --can-config and --can."""
    can.cli.add_bus_arguments(parser, group_title="CAN bus (python-can's options; any of them selects CAN)")
    group = parser._action_groups[-1]   # the group python-can just added
    group.add_argument("--can-config", metavar="FILE[#CONTEXT]", default=None,
                       help="a python-can config file (INI, as ~/.canrc or can.ini) and its section (default "
                            "'default'); the options above override it")
    if compact:
        group.add_argument("--can", metavar="SPEC", default=None,
                           help="the same in one string: INTERFACE:CHANNEL[,key=value...] (e.g. "
                                "socketcand:can0,host=127.0.0.1,port=29536) or @CONFIGFILE[#CONTEXT]")


def can_spec_from_args(args: argparse.Namespace) -> CanSpec | None:
    """The CAN bus named by a command's options (None: no CAN option given). UserError on a contradiction."""
    given = {k: getattr(args, k) for k in _CAN_BUS_DESTS if getattr(args, k, None) is not None}
    kwargs = dict(getattr(args, "bus_kwargs", None) or {})
    cfile = getattr(args, "can_config", None)
    compact = getattr(args, "can", None)
    if compact is not None:
        if given or kwargs or cfile:
            raise UserError(f"--can {compact} and python-can's bus options "
                            f"({', '.join('--' + k.replace('_', '-') for k in [*given, *kwargs][:3]) or '--can-config'})"
                            " both name the bus: give one of them")
        return parse_can_spec(compact)
    if not (given or kwargs or cfile):
        return None
    ctx = None
    if cfile:
        cfile, _, ctx = str(cfile).partition("#")
        cfile = os.path.expanduser(cfile)
    if not cfile and "interface" not in given:
        raise UserError("CAN bus: -i/--interface is missing (or give --can-config FILE with an `interface =` line)")
    return CanSpec({**given, **kwargs}, cfile or None, ctx or None)


# ------------------------------------------------------------------------------------------------ serial

class SerialLink:
    """A byte pipe to a board. `read()` returns what has arrived (waiting up to `timeout` for the first byte)."""

    def __init__(self, spec: SerialSpec | str, *, write_timeout: float = 5.0,
                 rx_log: BinaryIO | None = None, tx_log: BinaryIO | None = None):
        self.spec = spec if isinstance(spec, SerialSpec) else parse_serial_spec(spec)
        self.write_timeout = write_timeout
        self.rx_log, self.tx_log = rx_log, tx_log
        self.bytes_rx = 0
        self.bytes_tx = 0
        try:
            self.port = serial.serial_for_url(self.spec.url, baudrate=self.spec.baudrate, timeout=0,
                                              write_timeout=write_timeout, **self.spec.options)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise LinkError(f"cannot open {self.spec.describe()}: {exc}") from exc
        logger.info("opened %s", self.spec.describe())
        try:
            self._fd: int | None = self.port.fileno()
        except Exception:  # rfc2217 and some URL handlers have no file descriptor
            self._fd = None

    @property
    def name(self) -> str:
        return self.spec.describe()

    def fileno(self) -> int | None:
        return self._fd

    def write(self, data: bytes | bytearray | memoryview) -> None:
        """Write all of `data`; LinkTimeout if the board does not take it within write_timeout."""
        try:
            n = self.port.write(data)
        except serial.SerialTimeoutException as exc:
            raise LinkTimeout(f"{self.name}: write of {len(data)} bytes timed out after {self.write_timeout} s "
                              "(board not reading)") from exc
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"{self.name}: write failed: {exc}") from exc
        if n is not None and n < len(data):
            raise LinkTimeout(f"{self.name}: only {n} of {len(data)} bytes written in {self.write_timeout} s")
        self.bytes_tx += len(data)
        if self.tx_log is not None:
            self.tx_log.write(data)

    def read(self, timeout: float = 0.0, max_bytes: int = 1 << 20) -> bytes:
        """Bytes received so far (up to max_bytes); waits up to `timeout` s for the first one. b'' on timeout."""
        try:
            if timeout > 0:
                if self._fd is not None:
                    r, _, _ = select.select([self._fd], [], [], timeout)
                    if not r:
                        return b""
                else:
                    deadline = time.monotonic() + timeout
                    while not self.port.in_waiting and time.monotonic() < deadline:
                        time.sleep(0.0005)
            data = self.port.read(max_bytes)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"{self.name}: read failed (board gone?): {exc}") from exc
        if data:
            self.bytes_rx += len(data)
            if self.rx_log is not None:
                self.rx_log.write(data)
        return data

    def drain_input(self, quiet: float = 0.05, limit: float = 2.0) -> bytes:
        """Read until the line has been quiet for `quiet` s (at most `limit` s); returns what was read."""
        out = bytearray()
        end = time.monotonic() + limit
        while time.monotonic() < end:
            chunk = self.read(timeout=quiet)
            if not chunk:
                break
            out += chunk
        return bytes(out)

    def close(self) -> None:
        logger.debug("closing %s: %d bytes received, %d sent", self.name, self.bytes_rx, self.bytes_tx)
        try:
            self.port.close()
        except Exception:
            pass

    def __enter__(self) -> "SerialLink":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------------------------------------ CAN

class CanLink:
    """A python-can bus with counters. Frames are (arbitration_id, data, is_extended_id) tuples or can.Message."""

    def __init__(self, spec: CanSpec | str | Mapping[str, Any], *, send_timeout: float = 2.0):
        self.spec = spec if isinstance(spec, CanSpec) else parse_can_spec(spec)
        self.send_timeout = send_timeout
        cfg = self.spec.resolved()
        self.config = cfg
        self.frames_rx = 0
        self.frames_tx = 0
        self.errors = 0
        try:
            self.bus = can.Bus(**cfg)
        except (can.CanError, OSError, ValueError, TimeoutError, ImportError) as exc:
            raise LinkError(f"cannot open {self.spec.describe()}: {exc}") from exc
        logger.info("opened %s (can.Bus %s)", self.name, {k: v for k, v in cfg.items() if k != "single_handle"})

    @property
    def name(self) -> str:
        return self.spec.describe()

    def send(self, arbitration_id: int, data: bytes, extended: bool = False) -> None:
        msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended)
        self.send_message(msg)

    def send_message(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=self.send_timeout)
        except can.CanOperationError as exc:
            self.errors += 1
            raise LinkTimeout(f"{self.name}: send failed: {exc}") from exc
        except (can.CanError, OSError) as exc:
            self.errors += 1
            raise LinkError(f"{self.name}: send failed (bus gone?): {exc}") from exc
        self.frames_tx += 1

    def send_many(self, frames: Iterable[can.Message | tuple[int, bytes, bool]]) -> None:
        for f in frames:
            if isinstance(f, can.Message):
                self.send_message(f)
            else:
                self.send(*f)

    def recv(self, timeout: float = 0.0) -> can.Message | None:
        try:
            msg = self.bus.recv(timeout=timeout)
        except (can.CanError, OSError) as exc:
            self.errors += 1
            raise LinkError(f"{self.name}: receive failed (bus gone?): {exc}") from exc
        if msg is not None:
            if msg.is_error_frame:
                self.errors += 1
            self.frames_rx += 1
        return msg

    def recv_all(self, timeout: float = 0.0, limit: int = 100000) -> list[can.Message]:
        """Every frame already received, waiting up to `timeout` for the first."""
        out: list[can.Message] = []
        msg = self.recv(timeout)
        while msg is not None and len(out) < limit:
            out.append(msg)
            msg = self.recv(0.0)
        return out

    def close(self) -> None:
        logger.debug("closing %s: %d frames received, %d sent, %d errors", self.name, self.frames_rx, self.frames_tx,
                  self.errors)
        try:
            self.bus.shutdown()
        except Exception:
            pass

    def __enter__(self) -> "CanLink":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ------------------------------------------------------------------------------------------------ ISO-TP

class IsoTpLink:
    """The host end of the board's ISO-TP connection (ISO 15765-2, protocols/messages.yaml `can: isotp:`), over a
    CanLink that other traffic shares. can-isotp's TransportLayerLogic does segmentation, flow control and timeouts;
    it runs without a thread: the owner of the bus hands it the frames of the response id (`feed`) and calls
    `process()` from its receive loop, so one reader sees every frame of the bus. Transport errors (timeouts, a
    wrong sequence number, an overflow) are counted by class name in `errors`; an aborted message is lost whole."""

    def __init__(self, link: CanLink):
        import collections

        import isotp

        from protocols import canmap
        cfg = canmap.ISOTP
        self.link = link
        self.rx_id, self.tx_id = cfg.response_id, cfg.request_id
        self._rx: collections.deque = collections.deque()
        self.errors: dict[str, int] = {}
        self._isotp = isotp
        addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=cfg.request_id, rxid=cfg.response_id)
        # as a receiver the host asks for no pauses and no further flow control (it reads the bus at once); as a
        # sender it obeys the board's flow control; timeouts and padding are the connection's
        params = {"stmin": 0, "blocksize": 0, "tx_padding": cfg.padding, "wftmax": cfg.wft_max,
                  "rx_flowcontrol_timeout": cfg.n_bs_ms, "rx_consecutive_frame_timeout": cfg.n_cr_ms,
                  "tx_data_length": 8, "max_frame_size": cfg.max_message}
        self.logic = isotp.TransportLayerLogic(self._rxfn, self._txfn, addr, error_handler=self._error,
                                               params=params)

    def _rxfn(self, timeout: float):  # noqa: ARG002 - never blocks: frames come from feed()
        return self._rx.popleft() if self._rx else None

    def _txfn(self, msg) -> None:
        self.link.send(msg.arbitration_id, bytes(msg.data[:msg.dlc]))

    def _error(self, exc: Exception) -> None:
        name = type(exc).__name__
        self.errors[name] = self.errors.get(name, 0) + 1

    def feed(self, msg: can.Message) -> bool:
        """Take a frame of the response id (True), leave any other (False)."""
        if msg.arbitration_id != self.rx_id or msg.is_extended_id:
            return False
        self._rx.append(self._isotp.CanMessage(arbitration_id=msg.arbitration_id, dlc=msg.dlc,
                                               data=bytes(msg.data), extended_id=False))
        return True

    def send(self, data: bytes) -> None:
        """Queue one message and send what can go now (a single frame, or the first frame)."""
        self.logic.send(bytes(data))
        self.process()

    def process(self) -> list[bytes]:
        """Run the transport (fed frames, due consecutive frames, timeouts); the messages completed."""
        self.logic.process()
        out = []
        while self.logic.available():
            out.append(bytes(self.logic.recv()))
        return out

    @property
    def transmitting(self) -> bool:
        return self.logic.transmitting()
