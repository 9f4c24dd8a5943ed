"""`pyranav bench live`: the board's trajectory on screen while it is recorded (the prototype's laptop display).

    pyranav bench live --port /dev/ttyUSB0                 # a real board in LIVE mode over serial
    pyranav bench live --can pcan:PCAN_USBBUS1              # ... over CAN (any python-can interface spec)
    pyranav bench live --board hardware:3 --bench-config bench.yaml
    pyranav bench live --board twin --replay walk.rec      # no sensors: stream a recording in real time instead

The window shows the top view (ENU x/y) and the stance flag, updated ~5 times a second. Without a display (no
$DISPLAY, or --no-gui) it runs headless with matplotlib's Agg backend and writes the view to --snapshot PNG
every --snapshot-every seconds (atomically), so a remote bench still gets a picture. Everything received is
captured to --out DIR (raw.bin, nav.parquet, status, events; live sensor samples as DIR/live.rec).
Stop with Ctrl-C or --duration S.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from protocols.spec import LinkKind


def _board(args: argparse.Namespace, link: str):
    """The board to watch; an impossible board/link pair or a hardware board without its bench config is a
    usage error, found before anything starts."""
    from bench.boards.base import BoardError
    from bench.boards.hardware import HardwareBoard, make_board
    from bench.boards import parse_board
    from common.errors import UserError
    if args.port or args.can_spec:
        return HardwareBoard(serial=args.port, can=args.can_spec, name="live")
    desc = parse_board("--board", args.board)
    try:
        board = make_board(desc, link=link, bench_config=args.bench_config)
    except BoardError as exc:   # raised before any device is touched: what was asked cannot be built
        raise UserError(f"--board {args.board}: {exc}") from None
    if link not in board.links_offered:
        raise UserError(f"--board {args.board} --link {link}: this board offers "
                         f"{' and '.join(board.links_offered) or 'no link'}")
    return board


class View:
    def __init__(self, gui: bool):
        import matplotlib
        if not gui:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        self.plt = plt
        self.gui = gui
        self.fig, (self.ax, self.ax2) = plt.subplots(2, 1, figsize=(6, 7), gridspec_kw={"height_ratios": [4, 1]})
        (self.line,) = self.ax.plot([], [], "C3", lw=1.2)
        (self.head,) = self.ax.plot([], [], "ko", ms=5)
        (self.st,) = self.ax2.plot([], [], "C0", lw=0.8, drawstyle="steps-post")
        self.ax.set_xlabel("East x (m)")
        self.ax.set_ylabel("North y (m)")
        self.ax.set_aspect("equal", adjustable="datalim")
        self.ax.grid(alpha=0.3)
        self.ax2.set_ylim(-0.1, 1.1)
        self.ax2.set_ylabel("stance")
        self.ax2.set_xlabel("time (s)")
        if gui:
            plt.ion()
            plt.show(block=False)

    def update(self, nav: Any, title: str) -> None:
        if nav.n_outputs:
            p = nav.pos
            self.line.set_data(p[:, 0], p[:, 1])
            self.head.set_data([p[-1, 0]], [p[-1, 1]])
            t = (nav.t_us - nav.t_us[0]) * 1e-6
            self.st.set_data(t, nav.stance)
            self.ax.relim()
            self.ax.autoscale_view()
            self.ax2.set_xlim(max(0.0, t[-1] - 30.0), max(1.0, t[-1]))
        self.ax.set_title(title, fontsize=9)
        if self.gui:
            self.fig.canvas.draw_idle()
            self.plt.pause(0.001)

    def snapshot(self, path: Path) -> None:
        from common.files import save_figure
        save_figure(self.fig, path, dpi=80)


def _load_replay(args: argparse.Namespace):
    from bench import recording as R
    from common.errors import UserError
    try:
        rec = R.load(args.replay)
    except R.RecordingError:
        raise
    except Exception as exc:
        raise UserError(f"--replay {args.replay}: {exc}") from None
    if args.duration:   # replay only what will be watched, so the stream ends with the run
        rec = rec.crop(0.0, args.duration)
    return rec


def _check_args(args: argparse.Namespace) -> None:
    """Every option checked before a board starts; the CAN options resolved into args.can_spec."""
    from bench.transport import can_spec_from_args
    from common.errors import UserError
    args.can_spec = can_spec_from_args(args)
    if args.port and args.can_spec:
        raise UserError(f"--port {args.port} and {args.can_spec.describe()}: give the serial port or the CAN bus")
    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration {args.duration}: expected a positive number of seconds")
    if args.snapshot_every <= 0:
        raise UserError(f"--snapshot-every {args.snapshot_every}: expected a positive number of seconds")
    if args.divider < 1:
        raise UserError(f"--divider {args.divider}: expected an integer >= 1")
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise UserError(f"--out {args.out}: exists and is not a directory; expected a capture directory")
    from common.files import is_stdout
    if is_stdout(args.snapshot):
        raise UserError(f"--snapshot {args.snapshot}: the view is rewritten every --snapshot-every seconds; "
                         "give a PNG file name, not standard output")
    if Path(args.snapshot).is_dir():
        raise UserError(f"--snapshot {args.snapshot}: is a directory; expected a PNG file name")


def cmd_live(args: argparse.Namespace) -> int:
    from common.errors import UserError
    from bench.boards.base import BoardError
    from bench.replay import STREAM, Session, replay
    _check_args(args)
    gui = not args.no_gui and bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if not gui and not args.no_gui:
        print("bench live: no display: running headless (Agg), snapshots to", args.snapshot, file=sys.stderr)
    link: LinkKind = "can" if (args.can_spec or args.link == "can") else "serial"
    rec = _load_replay(args) if args.replay else None
    board = _board(args, link)
    view = View(gui)
    snap = Path(args.snapshot)
    out_dir = Path(args.out) if args.out else None
    try:
        board.start()
        sess, ctrl = Session.open_pair(board, link, keep_raw=out_dir is not None)
    except BoardError as exc:
        board.stop()
        if args.port or args.can_spec:   # the port or CAN bus the user named cannot be opened
            raise UserError(f"{'--port ' + args.port if args.port else args.can_spec.describe()}: {exc}") from None
        raise
    cap = sess.capture
    err: list[BaseException] = []
    done = threading.Event()
    stopping = threading.Event()   # set before the session closes: the worker's errors after that are ours
    worker = None
    t0 = time.monotonic()
    try:
        sess.ping()
        if rec is not None:
            def run() -> None:
                try:
                    replay(sess, rec, geometry=args.geometry, mode="realtime",
                           params={"nav_output_divider": args.divider}, ctrl=ctrl)
                except BaseException as exc:  # shown by the main thread
                    if not stopping.is_set():
                        err.append(exc)
                finally:
                    done.set()
            worker = threading.Thread(target=run, daemon=True)
            worker.start()
        else:
            sess.set_param("nav_output_divider", args.divider)
            sess.set_mode("live")
            sess.command("stream_start", streams=STREAM["imu"] | STREAM["mag"] | STREAM["nav"] | STREAM["status"])
        last_snap = 0.0
        while not done.is_set():
            if worker is None:
                sess.poll(0.2)
            else:
                done.wait(0.2)
            now = time.monotonic()
            nav = cap.nav_snapshot()    # the worker thread feeds the capture meanwhile
            dist = float(np.sum(np.linalg.norm(np.diff(nav.pos[:, :2], axis=0), axis=1))) if nav.n_outputs > 1 else 0
            title = (f"{board.name} over {link}: {nav.n_outputs} fixes, path {dist:.1f} m, "
                     f"{now - t0:.0f} s")
            view.update(nav, title)
            if now - last_snap >= args.snapshot_every:
                view.snapshot(snap)
                last_snap = now
            # with --replay the cropped recording ends the run; a live stream ends here
            if worker is None and args.duration and now - t0 >= args.duration:
                break
    except KeyboardInterrupt:
        pass
    except BoardError as exc:
        err.append(exc)
    finally:
        if worker is None:
            try:
                sess.command("stream_stop")
                sess.set_mode("idle")
            except Exception:
                pass
        elif worker.is_alive():
            done.wait(5.0)
        stopping.set()
        view.update(cap.nav_snapshot(), f"{board.name}: {cap.n_nav} fixes (final)")
        view.snapshot(snap)
        sess.close()
        if ctrl is not None:
            ctrl.close()
        board.stop()
        if worker is not None:
            worker.join(5.0)
        if out_dir is not None:
            cap.save(out_dir)
    if err:
        raise err[0]    # a BoardError is the device's message (exit 1); anything else is a bug
    print(f"bench live: {cap.n_nav} navigation fixes; snapshot {snap}" + (f"; capture in {out_dir}" if out_dir else ""))
    return 0


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("live", help="live trajectory view of a board while recording it",
                       description=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--port", help="serial port or pyserial URL of the board (e.g. /dev/ttyUSB0@921600)")
    g.add_argument("--board", default="twin", help="twin | qemu | hardware:UNIT (default twin)")
    p.add_argument("--bench-config", default=None, help="bench config file (hardware map) for --board hardware:N")
    from bench.transport import add_can_bus_arguments
    add_can_bus_arguments(p)   # a unit on a CAN bus: python-can's -i/-c/-b ..., --can-config, or --can SPEC
    p.add_argument("--link", choices=("serial", "can"), default="serial", help="link to a --board (default serial)")
    p.add_argument("--replay", default=None, metavar="RECORDING",
                   help="stream this recording in real time (boards without sensors, e.g. the twin)")
    p.add_argument("--geometry", choices=("paper", "triad"), default="triad")
    p.add_argument("--divider", type=int, default=10, help="nav_output_divider (default 10)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--no-gui", action="store_true", help="never open a window (Agg snapshots only)")
    p.add_argument("--snapshot", default="live.png", help="PNG written periodically and at the end (default live.png)")
    p.add_argument("--snapshot-every", type=float, default=2.0, metavar="S")
    p.add_argument("--out", default=None, metavar="DIR", help="save the capture here")
    p.set_defaults(func=cmd_live)
