"""ctypes access to the C core's navigation pipeline (build/core-tests/libpnshim.so, see shim.c).

`run_c(t, gyro, acc, mag, geometry, cfg, rate=..., mode=..., mag_t=...)` prepares the measurement rows exactly like
reference.pipeline.run and steps the float32 C pipeline over them, so differences between the two are differences
of the algorithms' implementations (float32 vs float64), not of the data path. Used by the golden-fixture generator,
tests/test_golden_pipeline.py and the firmware benchmark.
"""

from __future__ import annotations

import ctypes
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[3]
LIB = Path(os.environ.get("PYRANAV_SHIM", REPO / "build" / "core-tests" / "libpnshim.so"))
N_OUT = 44


def load(path: Path | None = None) -> ctypes.CDLL:
    p = Path(path or LIB)
    if not p.exists():
        raise FileNotFoundError(f"{p} not found: run `make -C firmware shim` first")
    lib = ctypes.CDLL(str(p))
    fp = ctypes.POINTER(ctypes.c_float)
    lib.shim_size.restype = ctypes.c_size_t
    lib.shim_defaults.argtypes = [ctypes.c_void_p]
    lib.shim_param.argtypes = [ctypes.c_void_p, ctypes.c_uint16, ctypes.c_uint32]
    lib.shim_param.restype = ctypes.c_int
    lib.shim_start.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_float, fp, fp, fp]
    lib.shim_step.argtypes = [ctypes.c_void_p, ctypes.c_uint64, fp, fp, fp, fp]
    u8 = ctypes.POINTER(ctypes.c_uint8)
    lib.shim_step_status.argtypes = [ctypes.c_void_p, ctypes.c_uint64, fp, fp, fp, u8, u8, fp]
    lib.shim_n_align.argtypes = [ctypes.c_void_p]
    lib.shim_n_align.restype = ctypes.c_uint32
    return lib


def _fp(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_float))


@dataclass
class CNavResult:
    p: np.ndarray
    v: np.ndarray
    q: np.ndarray
    bg: np.ndarray
    ba: np.ndarray
    P_diag: np.ndarray
    w: np.ndarray
    f: np.ndarray
    fdi_T: np.ndarray
    det_T: np.ndarray
    fault: np.ndarray
    status: np.ndarray
    stance: np.ndarray
    n_align: int


def prepare(t, gyro, acc, mag=None, geometry=None, cfg=None, *, rate=None, mode=None, sigma=None, mag_t=None,
            status=None, mag_status=None):
    """The same preparation as reference.pipeline.run: returns (cfg, H, rows (Zg, Za, Zm), C, r, sig (3,4), rate, mode,
    (St, Sm) the per-sample stream status (K, 4), absent sensors 0)."""
    from reference import pipeline as pl
    pi = pl.prepare_inputs(t, gyro, acc, mag, geometry, cfg, rate=rate, mode=mode, sigma=sigma, mag_t=mag_t,
                           status=status, mag_status=mag_status)
    sig = np.ones((3, 4), np.float32)
    for c, ch in enumerate(("gyro", "acc", "mag")):
        sig[c, :pi.N] = pi.sigma[ch]
    st = [np.zeros((pi.K, 4), np.uint8) for _ in range(2)]
    for a, b in zip(st, pi.status):
        a[:, :pi.N] = b
    return pi.cfg, pi.H, list(pi.rows), pi.geometry.C, pi.geometry.r, sig, pi.rate, pi.mode, tuple(st)


def run_c(t, gyro, acc, mag=None, geometry=None, cfg=None, *, rate=None, mode=None, sigma=None, mag_t=None,
          lib: ctypes.CDLL | None = None, t_us=None, status=None, mag_status=None) -> CNavResult:
    """Step the C pipeline over a record (arguments as reference.pipeline.run). t_us: the integer microsecond
    timestamps the device would see (default round(t * 1e6))."""
    from protocols import params as pparams
    lib = lib or load()
    cfg, H, (Zg, Za, Zm), C, r, sig, rate, mode, (St, Sm) = prepare(
        t, gyro, acc, mag, geometry, cfg, rate=rate, mode=mode, sigma=sigma, mag_t=mag_t, status=status,
        mag_status=mag_status)
    buf = ctypes.create_string_buffer(lib.shim_size())
    lib.shim_defaults(buf)
    for name, val in cfg.as_dict().items():
        p = pparams.get(name)
        rc = lib.shim_param(buf, p.id, pparams.to_bits(name, val))
        if rc != 0:
            raise ValueError(f"C core refused parameter {name} = {val} (code {rc})")
    n = C.shape[0]
    Cf = np.ascontiguousarray(C.reshape(n, 9), np.float32)
    rf = np.ascontiguousarray(r.reshape(n, 3), np.float32)
    sigf = np.ascontiguousarray(sig, np.float32)
    lib.shim_start(buf, n, 0 if mode == "paper" else 1, ctypes.c_float(rate), _fp(Cf), _fp(rf), _fp(sigf))
    K = Zg.shape[0]
    tu = np.round(np.asarray(t, float) * 1e6).astype(np.uint64) if t_us is None else np.asarray(t_us, np.uint64)
    zg = np.ascontiguousarray(Zg, np.float32)
    za = np.ascontiguousarray(Za, np.float32)
    zm = np.ascontiguousarray(Zm, np.float32)
    out = np.empty((K, N_OUT), np.float32)
    m = zg.shape[1]
    step = lib.shim_step_status
    St, Sm = np.ascontiguousarray(St), np.ascontiguousarray(Sm)
    base_g, base_a, base_m, base_o, base_s, base_sm = (x.ctypes.data for x in (zg, za, zm, out, St, Sm))
    P = ctypes.POINTER(ctypes.c_float)
    PU = ctypes.POINTER(ctypes.c_uint8)
    for k in range(K):
        step(buf, int(tu[k]), ctypes.cast(base_g + 4 * m * k, P), ctypes.cast(base_a + 4 * m * k, P),
             ctypes.cast(base_m + 4 * m * k, P), ctypes.cast(base_s + 4 * k, PU), ctypes.cast(base_sm + 4 * k, PU),
             ctypes.cast(base_o + 4 * N_OUT * k, P))
    o = out.astype(np.float64)
    return CNavResult(o[:, 0:3], o[:, 3:6], o[:, 6:10], o[:, 10:13], o[:, 13:16], o[:, 16:31], o[:, 31:34],
                      o[:, 34:37], o[:, 37:40], o[:, 40], o[:, 41].astype(np.int64), o[:, 42].astype(np.int64),
                      o[:, 43] != 0, int(lib.shim_n_align(buf)))
