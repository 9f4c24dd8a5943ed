"""The simulated unit on the REAL twin process (build/twin/pyranav-twin --sim): the real MPU9250/AK8963 driver
(firmware/drivers) brings up and reads the register fakes the bench feeds over the control channel, in LIVE mode;
driver-level faults reach the per-sensor status and FDI (nav_solution fault_mask)."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from bench.boards.twin import TwinBoard
from bench.replay import Session
from bench.unit import motion
from bench.unit.channel import SimChannel
from protocols import spec as pspec

FLAG = pspec.FLAGS["sensor_status"]
MODE_LIVE, IMU, MAG, NAV = 1, 0x01, 0x02, 0x04


pytestmark = pytest.mark.usefixtures("twin_binary")   # tests/conftest.py


def _spy(sim):
    """Keep what the bench sends (the register values) next to the real channel."""
    sent = []
    orig = sim.ch.samples

    def samples(acc, gyr, temp, mag, mag_valid, **kw):
        sent.append((acc.copy(), gyr.copy(), mag.copy(), np.asarray(mag_valid).copy()))
        return orig(acc, gyr, temp, mag, mag_valid, **kw)
    sim.ch.samples = samples
    return sent


def _live(board, player, n, streams, params=None):
    """prime, LIVE mode, stream, play n samples while reading the board, barrier; -> (session, twin stats)."""
    sess = Session.open(board, "serial")
    sess.ping()
    for k, v in (params or {}).items():
        sess.set_param(k, v)
    player.prime()
    sess.command("set_mode", mode=MODE_LIVE)
    sess.command("stream_start", streams=streams)
    th = threading.Thread(target=player.play, args=(n,), daemon=True)
    th.start()
    while th.is_alive():
        sess.poll(0.05)
    th.join()
    player.check()
    stats = board.sim.barrier(idle=lambda: sess.poll(0.01))
    return sess, stats


def test_real_driver_reads_the_register_fakes_in_live_mode():
    asa = [[176, 128, 90], [150, 160, 170], [128, 128, 128], [200, 100, 140]]
    with TwinBoard(serial="tcp", unit={"unit_id": 9, "seed": 21, "asa": asa}) as b:
        # the driver's bring-up of chip 0, as the fake saw it (register, value, unit time)
        log = b.sim.register_log(0)
        assert log[0][:2] == (0x6B, 0x80)                           # H_RESET first
        assert log[1][:2] == (0x6B, 0x01) and log[1][2] - log[0][2] >= 100_000   # wake >= 100 ms later
        last = {}
        for r, v, _ in log:
            last[r] = v
        assert (last[0x1C], last[0x1B], last[0x19], last[0x1A], last[0x38]) == (0x18, 0x18, 0x00, 0x01, 0x01)
        assert last[0x6A] & 0x20 and last[0x27] == 0x88              # I2C master on; slave 0 reads ST1..ST2
        ak = [v for r, v, _ in log if r == 0x63]                      # AK8963 writes through slave 0
        assert ak[-1] == 0x16                                         # 16-bit continuous 100 Hz, last
        boot = b.sim.barrier()
        for c in boot["chips"]:
            assert c["fuse_reads_ok"] >= 3 and c["early_access"] == 0 and c["fast_writes"] == 0
            assert c["who_am_i"] == 0x71 and c["drv_status"] == 0
        sent = _spy(b.sim)
        R0 = motion.attitude_up(np.array([0.2, 0.1, 0.97]), 0.4)
        m = motion.PoseMotion(R0)
        m.turn_to(motion.attitude_up(np.array([0.9, 0.1, 0.4]), 1.0), 300)
        n = 1500
        sess, stats = _live(b, b.sim.player(m, session=1), n, IMU | MAG)
        st = sess.get_status()
    cap = sess.capture
    acc = np.concatenate([s[0] for s in sent])
    gyr = np.concatenate([s[1] for s in sent])
    assert len(acc) == n + 1
    got_a = np.stack([np.asarray(f["accel"]).reshape(4, 3) for _, _, f in cap.imu])
    got_g = np.stack([np.asarray(f["gyro"]).reshape(4, 3) for _, _, f in cap.imu])
    # every live sample is the bench's registers of one sample, through SPI burst reads and the driver, in order
    assert len(got_a) == n
    np.testing.assert_array_equal(got_a, acc[1:])
    np.testing.assert_array_equal(got_g, gyr[1:])
    assert not any(np.any(np.asarray(f["status"])) for _, _, f in cap.imu)
    # the magnetometer: AK8963 registers -> fuse-ROM adjustment -> accel axes (x = y_ak, y = x_ak, z = -z_ak)
    mag = np.concatenate([s[2][s[3]] for s in sent])
    adj = ((np.asarray(asa, np.float32) - 128.0) / 256.0 + 1.0).astype(np.float32)
    h = mag.astype(np.float32) * adj[None]                      # the driver's float32 product
    h = np.stack([h[..., 1], h[..., 0], -h[..., 2]], axis=-1)
    adjusted = np.trunc(h + np.copysign(np.float32(0.5), h)).astype(int)    # sat16: half away from zero
    got_m = np.stack([np.asarray(f["mag"]).reshape(4, 3) for _, _, f in cap.mag]).astype(int)
    assert len(got_m) >= n // 10 - 2 and len({tuple(g.ravel()) for g in got_m}) > 5
    for i in range(4):   # the four AK8963s measure on their own 100 Hz clocks: each reports one of its samples
        want = {tuple(v) for v in adjusted[:, i]}
        assert sum(tuple(g) in want for g in got_m[1:, i]) == len(got_m) - 1, i
    for c in stats["chips"]:
        assert c["burst_reads"] == n + 1 and c["drv_stale"] == 0 and c["drv_stuck"] == 0
        assert c["int_pulses"] >= n
    assert stats["lockstep"] == 1 and stats["late"] == 0
    assert list(st["sensor_who_am_i"]) == [0x71] * 4 and not np.any(st["sensor_seen"])


def _first_bit(nav, bit):
    k = np.flatnonzero((nav.fault_mask.astype(int) >> bit) & 1)
    return int(nav.sample_seq[k[0]]) if k.size else None


def test_driver_faults_reach_status_and_fdi():
    faults = [{"kind": "who_am_i", "sensor": 2, "value": 0x00},          # fails at bring-up
              {"kind": "drdy", "sensor": 1, "at_s": 1.0, "mode": "stopped"},
              {"kind": "freeze", "sensor": 3, "at_s": 2.0},             # a stuck register
              {"kind": "hofl", "sensor": 0, "at_s": 3.0}]               # AK8963 overflow
    with TwinBoard(serial="tcp", unit={"unit_id": 5, "seed": 3, "faults": faults}) as b:
        boot = b.sim.barrier()
        assert boot["present"] == 3 and boot["chips"][2]["who_am_i"] == 0x00
        m = motion.PoseMotion(motion.attitude_up(np.array([0.1, -0.2, 0.97]), 0.3))
        sess, stats = _live(b, b.sim.player(m, session=2), 4500, IMU | NAV, {"nav_output_divider": 10})
        st = sess.get_status()
    cap = sess.capture
    status = np.stack([np.asarray(f["status"]) for _, _, f in cap.imu]).astype(int)
    seq = np.array([s for s, _, _ in cap.imu])
    # per-sample flags on the live stream
    assert np.all(status[:, 2] & FLAG["missing"])

    def first(col, flag):
        k = np.flatnonzero(status[:, col] & flag)
        return int(seq[k[0]]) if k.size else None
    assert 1000 <= first(1, FLAG["no_drdy"]) <= 1005 and 1000 <= first(1, FLAG["stale"]) <= 1010
    assert 1005 <= first(1, FLAG["stuck"]) <= 1025      # MPU_STUCK_LIMIT stale reads in a row
    # (seq counts samples read: the late reads around sensor 1's fault lost a few, so later seqs lag the motion)
    assert 2000 <= first(3, FLAG["stuck"]) <= 2010 and first(3, FLAG["stale"]) is None
    assert 2990 <= first(0, FLAG["mag_overflow"]) <= 3012
    assert not np.any(status[:999, [0, 1, 3]])          # nothing before the faults
    # the status: the driver's state and latched flags, WHO_AM_I as answered
    assert list(st["sensor_who_am_i"]) == [0x71, 0x71, 0x00, 0x71]
    assert st["sensor_state"][2] == FLAG["missing"]
    assert st["sensor_seen"][1] & (FLAG["no_drdy"] | FLAG["stale"] | FLAG["stuck"]) == \
        FLAG["no_drdy"] | FLAG["stale"] | FLAG["stuck"]
    assert st["sensor_seen"][3] & FLAG["stuck"] and not st["sensor_seen"][3] & FLAG["stale"]
    assert st["sensor_seen"][0] & FLAG["mag_overflow"] and not st["sensor_seen"][0] & FLAG["stuck"]
    # FDI: each unusable sensor is out of the fusion and reported in nav_solution.fault_mask, from its fault on
    nav = cap.nav_log()
    assert _first_bit(nav, 2) <= 10
    assert 1000 <= _first_bit(nav, 1) <= 1040
    assert 2000 <= _first_bit(nav, 3) <= 2030
    assert 2990 <= _first_bit(nav, 0) <= 3030
    assert np.all(np.isfinite(nav.pos)) and np.max(np.abs(nav.pos)) < 0.5   # still unit: the rest navigates
    assert stats["chips"][1]["drv_late"] >= 3 and stats["chips"][3]["drv_stuck"] > 2000


def test_reset_reruns_the_bring_up_and_bad_control_messages_drop_the_client():
    with TwinBoard(serial="tcp", unit={"unit_id": 4, "seed": 1}) as b:
        sess = Session.open(b, "serial")
        sess.ping()
        assert list(sess.get_status()["sensor_who_am_i"]) == [0x71] * 4
        b.sim.ch.fault(1, "who_am_i", 0x68)          # an MPU-6050 answers from now on: seen at the next bring-up
        b.sim.barrier()
        sess.command("reset")
        sess.ping()
        st = sess.get_status()
        assert st["sensor_who_am_i"][1] == 0x68 and st["sensor_state"][1] == FLAG["missing"]
        # garbage on the control channel: that client is dropped, the twin goes on and takes the next one
        host, port = b.sim_addr
        with socket.create_connection((host, port)) as s:
            s.sendall(b"\x7f\x02\x00ab")
            s.settimeout(10.0)
            assert s.recv(10) == b""                 # closed by the twin
        ch = SimChannel(host, port)
        assert ch.query()["bad"] == 1
        ch.close()
        sess.ping()
        # the twin's log line reaches the board's output reader asynchronously (late on a loaded host)
        deadline = time.monotonic() + 10.0
        while "malformed control message" not in b.last_output() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "malformed control message" in b.last_output()
