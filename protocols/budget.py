"""Link budget computed from the definition (frame sizes from messages.yaml, CAN frame counts from the mapping),
so the table in docs/protocol.md cannot drift: `pyranav protocol budget` prints it.

Serial: 8N1 -> 10 bits per byte; 921600 baud = 92160 B/s per direction (full duplex). A frame costs
COBS(header 9 + payload + CRC 2) + 1 delimiter bytes. QEMU's emulated USART accepts only ~10-18 kB/s of input
(NOTES-platform.md), so host->board streams into QEMU must stay under ~10 kB/s.
CAN: classic base frame with 8 data bytes = 111 bits incl. 3-bit interframe space, plus stuff bits: worst case
floor((98 - 1) / 4) = 24 (every 4 bits after the first of the 98 stuffed bits), typical = exact stuffing of frames
of a seeded synthetic walk stream. One shared bus carries every direction.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from protocols import can as pcan, canmap, params, serial, spec

SERIAL_BAUD = 921600
SERIAL_BPS = SERIAL_BAUD / 10.0          # bytes/s, 8N1
QEMU_INPUT_BPS = 10_000.0                # conservative end of the measured 10-18 kB/s
CAN_BITRATE = int(spec.CAN["bitrate"])
RATES = (100, 250, 500, 1000)
MAG_RATE = 100
LOAD_LIMIT = 0.80                        # keep links below 80 % for jitter and retransmission headroom


def can_frame_bits(cid: int, data: bytes) -> tuple[int, int]:
    """(bits on the wire incl. stuff bits and 3-bit IFS, stuff bits) of a classic base-format data frame."""
    bits = [0]                                                   # SOF
    bits += [(cid >> (10 - i)) & 1 for i in range(11)]           # identifier
    bits += [0, 0, 0]                                            # RTR, IDE, r0
    bits += [(len(data) >> (3 - i)) & 1 for i in range(4)]       # DLC
    for b in data:
        bits += [(b >> (7 - i)) & 1 for i in range(8)]
    crc = 0
    for b in bits:                                               # CRC-15 (poly 0x4599) over SOF..data
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    bits += [(crc >> (14 - i)) & 1 for i in range(15)]
    stuff, run, last = 0, 0, None
    for b in bits:                                               # a stuff bit after 5 equal bits (counts itself)
        if b == last:
            run += 1
        else:
            run, last = 1, b
        if run == 5:
            stuff += 1
            last, run = 1 - b, 1
    return len(bits) + stuff + 1 + 2 + 7 + 3, stuff              # + CRC delim, ACK, EOF, IFS


def can_worst_bits(dlc: int = 8) -> int:
    stuffed = 1 + 11 + 3 + 4 + 8 * dlc + 15
    return stuffed + (stuffed - 1) // 4 + 1 + 2 + 7 + 3


class _Lcg:
    """Tiny deterministic generator (not numpy's, whose streams may change between versions: the budget table in
    the docs must not)."""

    def __init__(self, seed: int) -> None:
        self.x = seed & 0xFFFFFFFF

    def uniform(self, lo: float, hi: float, n: int) -> np.ndarray:
        out = []
        for _ in range(n):
            self.x = (self.x * 1664525 + 1013904223) & 0xFFFFFFFF
            out.append(lo + (hi - lo) * self.x / 2**32)
        return np.array(out)


def _synthetic_frames(rng: _Lcg, n: int = 200) -> dict[str, list[Any]]:
    """CAN frames of a plausible walk: accel around 1 g on tilted faces, gyro swings, nav drifting."""
    imu, mag, nav = [], [], []
    base = np.array([[-1177, 0, 1665], [0, -1177, 1665], [1177, 0, 1665], [0, 1177, 1665]])
    for k in range(n):
        acc = base + rng.uniform(-500, 500, 12).reshape(4, 3).astype(int)
        gyr = rng.uniform(-1500, 1500, 12).reshape(4, 3).astype(int)
        imu += pcan.imu_sample_to_frames(k, 1000 * k, acc, gyr, [0, 0, 0, 0])
        mag += pcan.encode("mag_sample", k, 10000 * k, mag=rng.uniform(-500, 500, 12).reshape(4, 3).astype(int),
                           status=[0] * 4)
        q = rng.uniform(-1, 1, 4)
        nav += pcan.encode("nav_solution", k, 1000 * k, sample_seq=k, pos=rng.uniform(-50, 50, 3),
                           vel=rng.uniform(-3, 3, 3), quat=q / np.linalg.norm(q), cov=rng.uniform(0, 2e-3, 9),
                           parity=float(rng.uniform(0, 6, 1)[0]), stance_bitmap=int(rng.uniform(0, 2**32, 1)[0]),
                           stance_count=10, stance=k % 2, fault_mask=0)
    return {"imu": imu, "mag": mag, "nav": nav}


def _typical_bits(frames: list[Any]) -> float:
    return float(np.mean([can_frame_bits(f.arbitration_id, bytes(f.data))[0] for f in frames]))


def _frames_per(message: str) -> int:
    return sum(fr.n_inst for fr in canmap.GROUP_BY_MESSAGE[message].frames)


def compute() -> dict[str, Any]:
    """The budget as data: serial rows, CAN rows, frame sizes."""
    fb = {name: serial.frame_bytes(name) for name in ("imu_sample", "imu_compact", "mag_sample", "nav_solution",
                                                     "flow_credit", "status")}
    credit_every = int(params.get("flow_credit_every").default)
    serial_rows = []
    for rate in RATES:
        for fmt in ("imu_sample", "imu_compact"):
            for with_mag in (False, True):
                for div in sorted({1, max(1, rate // 100)}):
                    up = rate * fb[fmt] + (MAG_RATE * fb["mag_sample"] if with_mag else 0)
                    nav = rate / div * fb["nav_solution"]
                    credit = rate / credit_every * fb["flow_credit"]
                    live = up + nav + fb["status"]                   # board -> host in live mode (1 Hz status)
                    replay_in = up                                   # host -> board in replay
                    replay_out = nav + credit
                    serial_rows.append({
                        "rate_hz": rate, "format": "full" if fmt == "imu_sample" else "compact",
                        "mag_100hz": with_mag, "nav_divider": div,
                        "live_Bps": live, "live_load": live / SERIAL_BPS,
                        "replay_in_Bps": replay_in, "replay_in_load": replay_in / SERIAL_BPS,
                        "replay_out_Bps": replay_out, "replay_out_load": replay_out / SERIAL_BPS,
                        "fits_serial": max(live, replay_in, replay_out) <= LOAD_LIMIT * SERIAL_BPS,
                        "fits_qemu_input": replay_in <= QEMU_INPUT_BPS})
    syn = _synthetic_frames(_Lcg(7))
    typ = {k: _typical_bits(v) for k, v in syn.items()}
    worst = can_worst_bits(8)
    n_imu, n_mag, n_nav = _frames_per("imu_sample"), _frames_per("mag_sample"), _frames_per("nav_solution")
    can_rows = []
    for rate in RATES:
        for with_mag in (False, True):
            for div in sorted({1, max(1, rate // 100)}):
                fps = {"imu": rate * n_imu, "mag": MAG_RATE * n_mag if with_mag else 0, "nav": rate / div * n_nav,
                       "credit": rate / credit_every}
                total = sum(fps.values())
                bits_typ = (fps["imu"] * typ["imu"] + fps["mag"] * typ["mag"] + fps["nav"] * typ["nav"]
                            + fps["credit"] * typ["nav"])
                bits_worst = total * worst
                can_rows.append({"rate_hz": rate, "mag_100hz": with_mag, "nav_divider": div, "frames_per_s": total,
                                 "load_typical": bits_typ / CAN_BITRATE, "load_worst": bits_worst / CAN_BITRATE,
                                 "fits_can": bits_worst <= LOAD_LIMIT * CAN_BITRATE})
    return {"serial_baud": SERIAL_BAUD, "serial_Bps": SERIAL_BPS, "qemu_input_Bps": QEMU_INPUT_BPS,
            "can_bitrate": CAN_BITRATE, "load_limit": LOAD_LIMIT, "frame_bytes": fb,
            "can_frames_per_message": {"imu_sample": n_imu, "mag_sample": n_mag, "nav_solution": n_nav},
            "can_bits_per_frame": {"nominal": 111, "worst": worst, **{f"typical_{k}": v for k, v in typ.items()}},
            "flow_credit_every": credit_every, "serial": serial_rows, "can": can_rows}


def table(b: dict[str, Any] | None = None) -> str:
    """Markdown tables of compute()."""
    b = b or compute()
    fb = b["frame_bytes"]
    o = ["Serial frame bytes on the wire (COBS + delimiter): "
         + ", ".join(f"{k} {v}" for k, v in fb.items()) + ".",
         "CAN frames per message: " + ", ".join(f"{k} {v}" for k, v in b["can_frames_per_message"].items())
         + f"; bits per 8-byte frame: nominal 111, worst {b['can_bits_per_frame']['worst']}, typical "
         + ", ".join(f"{k[8:]} {v:.1f}" for k, v in b["can_bits_per_frame"].items() if k.startswith("typical"))
         + ".", "",
         f"Serial {b['serial_baud']} baud 8N1 ({b['serial_Bps']:.0f} B/s per direction); flow_credit every "
         f"{b['flow_credit_every']} samples; status 1 Hz in live. Fits = every direction <= "
         f"{100 * b['load_limit']:.0f} %; QEMU = replay input <= {b['qemu_input_Bps'] / 1000:.0f} kB/s.", "",
         "| rate Hz | samples | mag 100 Hz | nav div | live B/s (load) | replay in B/s (load) | replay out B/s (load) "
         "| fits serial | fits QEMU input |",
         "|---:|---|---|---:|---:|---:|---:|---|---|"]
    for r in b["serial"]:
        o.append(f"| {r['rate_hz']} | {r['format']} | {'yes' if r['mag_100hz'] else 'no'} | {r['nav_divider']} "
                 f"| {r['live_Bps']:.0f} ({100 * r['live_load']:.1f} %) "
                 f"| {r['replay_in_Bps']:.0f} ({100 * r['replay_in_load']:.1f} %) "
                 f"| {r['replay_out_Bps']:.0f} ({100 * r['replay_out_load']:.1f} %) "
                 f"| {'yes' if r['fits_serial'] else 'NO'} | {'yes' if r['fits_qemu_input'] else 'no'} |")
    o += ["", f"CAN {b['can_bitrate'] // 1000} kbit/s classic, one bus for all traffic (samples, mag, nav, "
          f"flow_credit). Fits = worst-case stuffing <= {100 * b['load_limit']:.0f} %.", "",
          "| rate Hz | mag 100 Hz | nav div | frames/s | load typical | load worst | fits CAN |",
          "|---:|---|---:|---:|---:|---:|---|"]
    for r in b["can"]:
        o.append(f"| {r['rate_hz']} | {'yes' if r['mag_100hz'] else 'no'} | {r['nav_divider']} "
                 f"| {r['frames_per_s']:.0f} | {100 * r['load_typical']:.1f} % | {100 * r['load_worst']:.1f} % "
                 f"| {'yes' if r['fits_can'] else 'NO'} |")
    return "\n".join(o) + "\n"
