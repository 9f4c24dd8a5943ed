"""Dense oracle for the EKF (SPEC.md section 7) against the hand-optimised `reference.ekf`.

`predict` works on blocks of F P F^T and `update_block` on an expanded Joseph form; here both are compared with the
textbook dense formulas built from the SPEC text alone: the 15x15 F = I + A dt with A's four nonzero blocks, the
diagonal Q, K = P H^T (H P H^T + R)^-1 with the SPEC 7.1 gain constraints, P+ = (I - K H) P (I - K H)^T + K R K^T,
dx = K y injected as SPEC 7.4 says (rotations from scipy, not from reference.ins).

Error bounds are entrywise and follow from standard rounding analysis, so tiny and huge entries are held to their own
scale, not to ||P||:
- predict: |P_code - P_dense| <= C_PREDICT eps (|F| |P| |F|^T + Q): every term of a sum of products is bounded by
  that magnitude matrix, both computations round each term and the sum.
- update: the gain carries the inversion error of S. The code inverts by cofactors, which is equivariant under the
  diagonal scaling Sc = D^-1 S D^-1 (D = sqrt diag S) and whose minors and determinant cancel down to the small
  eigenvalues: its relative error is ~ eps kappa with kappa = ||Sc||_F^m / |det Sc| (>= cond2(Sc), = cond2^2 when
  two eigenvalues are small; kappa = 1 for a scalar update). With
  Kmag = |P H^T| |S^-1| the magnitudes of the expanded Joseph terms are
  M = |P| + Kmag |H P| + (Kmag |H P|)^T + Kmag |S| Kmag^T, and |P+_code - P+_dense| <= C_UPDATE eps kappa M; dx and
  the NIS likewise with Kmag |y| and |y|^T |S^-1| |y|.
The constants are a small multiple of the number of rounded operations per entry (they are not fitted to pass: the
largest observed ratio is printed by -s and stays well below them, and `test_bounds_are_tight` checks that one wrong
entry of F or one wrong Joseph term is far outside them).
"""

from __future__ import annotations

import itertools
import zlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from reference import ekf

EPS = float(np.finfo(np.float64).eps)
NX = 15
IP, IV, ITH, IBG, IBA = 0, 3, 6, 9, 12
C_PREDICT = 64.0   # F P F^T: 2 x 15-term sums of products + Q + symmetrisation, both sides rounded
C_UPDATE = 64.0    # cofactor 3x3 inverse, K, the expanded Joseph form (<= 3-term sums), both sides rounded
G = 9.80665
BIAS_OPTIONS = list(itertools.product((True, False), repeat=2))   # (use_bg, use_ba)
SIGMAS = dict(acc_psd=0.1, gyro_psd=1e-4, bg_rw=3e-5, ba_rw=1e-3)


# ---- the SPEC, written out densely ------------------------------------------------------------------------------
def skew(a: np.ndarray) -> np.ndarray:
    """[a x]: skew(a) @ b == cross(a, b) (SPEC 0)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def dense_F(R: np.ndarray, f_n: np.ndarray, dt: float) -> np.ndarray:
    """F = I + A dt, A[dp,dv] = I, A[dv,dth] = -[f_n x], A[dv,dba] = -R, A[dth,dbg] = -R (SPEC 7 Predict)."""
    A = np.zeros((NX, NX))
    A[IP:IP + 3, IV:IV + 3] = np.eye(3)
    A[IV:IV + 3, ITH:ITH + 3] = -skew(f_n)
    A[IV:IV + 3, IBA:IBA + 3] = -R
    A[ITH:ITH + 3, IBG:IBG + 3] = -R
    return np.eye(NX) + A * dt


def spec_Q(dt: float, use_bg: bool, use_ba: bool) -> np.ndarray:
    """Q diagonal: dv sigma_acc^2 dt, dth sigma_gyro^2 dt, dbg / dba their random walks (0 when disabled)."""
    q = np.zeros(NX)
    q[IV:IV + 3] = SIGMAS["acc_psd"] ** 2 * dt
    q[ITH:ITH + 3] = SIGMAS["gyro_psd"] ** 2 * dt
    q[IBG:IBG + 3] = SIGMAS["bg_rw"] ** 2 * dt if use_bg else 0.0
    q[IBA:IBA + 3] = SIGMAS["ba_rw"] ** 2 * dt if use_ba else 0.0
    return q


def code_Q(dt: float, use_bg: bool, use_ba: bool) -> np.ndarray:
    return ekf.process_noise(dt, SIGMAS["acc_psd"], SIGMAS["gyro_psd"], SIGMAS["bg_rw"], SIGMAS["ba_rw"],
                             use_bg, use_ba)


def constrain(K: np.ndarray, R: np.ndarray, lock: int) -> np.ndarray:
    """SPEC 7.1 gain constraints: bit0 K[dth_z] = 0 and K[dbg] -= u (u^T K[dbg]), u = R^T e_z; bit1 K[dbg] = 0."""
    K = K.copy()
    if lock & 1:
        u = R.T @ np.array([0.0, 0.0, 1.0])
        K[ITH + 2] = 0.0
        K[IBG:IBG + 3] -= np.outer(u, u @ K[IBG:IBG + 3])
    if lock & 2:
        K[IBG:IBG + 3] = 0.0
    return K


def dense_update(P: np.ndarray, i0: int, m: int, r: float, y: np.ndarray, R: np.ndarray, lock: int) -> dict:
    """Textbook update with H selecting states i0..i0+m-1, R = r I, and its entrywise error bounds."""
    H = np.zeros((m, NX))
    H[np.arange(m), i0 + np.arange(m)] = 1.0
    S = H @ P @ H.T + r * np.eye(m)
    # inverted equilibrated (Sc = D^-1 S D^-1, unit diagonal): LU of the raw S would lose eps cond(S) on wide scales
    d = np.sqrt(np.diag(S))
    Sc = S / np.outer(d, d)
    Sci = np.linalg.inv(Sc)
    Si = Sci / np.outer(d, d)
    K = constrain(P @ H.T @ Si, R, lock)
    A = np.eye(NX) - K @ H
    Pp = A @ P @ A.T + r * K @ K.T
    Pp = 0.5 * (Pp + Pp.T)
    # sensitivity of the code's cofactor inverse: the cofactors and det cancel down to the small eigenvalues, so it
    # loses eps ||Sc||^m / |det Sc| (>= cond2: = cond2^2 for two small eigenvalues), not the eps cond2 of LU
    kappa = float(np.linalg.norm(Sc) ** m / abs(np.linalg.det(Sc)))
    Kmag = np.abs(P @ H.T) @ np.abs(Si)
    if lock & 1:  # the projection adds |u| |u|^T |K[dbg]| at most
        u = np.abs(R[2])
        Kmag[IBG:IBG + 3] += np.outer(u, u @ Kmag[IBG:IBG + 3])
    KHP = Kmag @ np.abs(H @ P)
    M = np.abs(P) + KHP + KHP.T + Kmag @ np.abs(S) @ Kmag.T
    scale = C_UPDATE * EPS * kappa
    return dict(P=Pp, dx=K @ y, nis=float(y @ Si @ y), kappa=kappa, tol_P=scale * M,
                tol_dx=scale * (Kmag @ np.abs(y)), tol_nis=scale * float(np.abs(y) @ np.abs(Si) @ np.abs(y)))


# ---- random inputs ----------------------------------------------------------------------------------------------
def random_attitude(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A uniformly random unit quaternion [w, x, y, z] and its rotation matrix (scipy: scalar-last)."""
    rot = Rotation.random(random_state=rng)
    x, y, z, w = rot.as_quat()
    return np.array([w, x, y, z]), rot.as_matrix()


def random_cov(rng: np.random.Generator, use_bg: bool, use_ba: bool, log10_sd: tuple[float, float]) -> np.ndarray:
    """P = D (L L^T / n) D from a random factor L, standard deviations D = 10^U(log10_sd); a disabled bias block is
    zero (SPEC 4: zero P0 and Q), which makes P only semidefinite, as in the filter."""
    L = rng.standard_normal((NX, NX + 3))
    D = np.diag(10.0 ** rng.uniform(*log10_sd, NX))
    P = D @ (L @ L.T / L.shape[1]) @ D
    for on, i0 in ((use_bg, IBG), (use_ba, IBA)):
        if not on:
            P[i0:i0 + 3, :] = 0.0
            P[:, i0:i0 + 3] = 0.0
    return 0.5 * (P + P.T)


SCALES = {"unit": (-0.5, 0.5), "wide": (-8.0, 4.0)}   # sd 0.3..3, and 1e-8..1e4 (variances 1e-16..1e8)
DTS = (1e-4, 1e-3, 1e-2, 0.1, 1.0)


def _seed(*parts: object) -> int:
    """A fixed seed per test case (crc32 of its parameters: stable across runs and machines)."""
    return zlib.crc32(repr(parts).encode())


# ---- predict ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("use_bg,use_ba", BIAS_OPTIONS)
def test_process_noise_is_the_spec_diagonal(use_bg, use_ba):
    for dt in DTS:
        np.testing.assert_allclose(code_Q(dt, use_bg, use_ba), spec_Q(dt, use_bg, use_ba), rtol=4 * EPS, atol=0)


@pytest.mark.parametrize("scale", sorted(SCALES))
@pytest.mark.parametrize("use_bg,use_ba", BIAS_OPTIONS)
def test_predict_is_dense_F_P_Ft_plus_Q(use_bg, use_ba, scale):
    rng = np.random.default_rng(_seed("predict", use_bg, use_ba, scale))
    worst = 0.0
    for dt in DTS:
        for _ in range(12):
            _, R = random_attitude(rng)
            f_n = np.array([0.0, 0.0, G]) + rng.normal(0.0, 6.0, 3)
            P = random_cov(rng, use_bg, use_ba, SCALES[scale])
            qd = code_Q(dt, use_bg, use_ba)
            F = dense_F(R, f_n, dt)
            want = F @ P @ F.T + np.diag(spec_Q(dt, use_bg, use_ba))
            want = 0.5 * (want + want.T)
            tol = C_PREDICT * EPS * (np.abs(F) @ np.abs(P) @ np.abs(F).T + np.diag(qd))
            got = P.copy()
            ekf.predict(got, R, f_n, dt, qd)
            err = np.abs(got - want)
            bad = np.argwhere(err > tol)
            assert bad.size == 0, (f"dt={dt}: predict differs from F P F^T + Q at {bad[:5].tolist()}: "
                                   f"{err[tuple(bad[0])]:.3e} > bound {tol[tuple(bad[0])]:.3e}")
            np.testing.assert_array_equal(got, got.T)
            for on, i0 in ((use_bg, IBG), (use_ba, IBA)):   # a disabled block never changes: exactly zero
                if not on:
                    assert not got[i0:i0 + 3].any() and not got[:, i0:i0 + 3].any()
            worst = max(worst, float(np.max(err / np.where(tol > 0, tol, 1.0))) * C_PREDICT)
            # the brief's norm-relative figure, far inside float64
            assert np.max(err) <= 1e-12 * np.max(np.abs(want))
    print(f"predict {scale} bg={use_bg} ba={use_ba}: max error = {worst:.2f} eps x magnitude (bound {C_PREDICT})")


# ---- updates ----------------------------------------------------------------------------------------------------
UPDATES = {"zupt": (IV, 3), "aru": (IBG, 3), "mag": (ITH + 2, 1)}   # name: observed states i0..i0+m-1


def random_rvar(rng: np.random.Generator, kind: str, P: np.ndarray) -> float:
    """r from 1e-3 to 10 x the mean prior variance of the observed states: strong and weak updates (in a weak one
    K R K^T matters)."""
    i0, m = UPDATES[kind]
    return float(np.trace(P[i0:i0 + m, i0:i0 + m])) / m * 10.0 ** rng.uniform(-3.0, 1.0)


def _residual(kind: str, rng: np.random.Generator, v: np.ndarray) -> np.ndarray:
    if kind == "zupt":
        return -v                              # y = -v
    if kind == "aru":
        return rng.normal(0.0, 0.01, 3)        # y = w - b_g
    return np.array([rng.uniform(-np.pi, np.pi)])   # y = wrap(yaw_m - yaw) in (-pi, pi]


def _check_update(P: np.ndarray, kind: str, lock: int, rng: np.random.Generator, r: float | None = None) -> float:
    """Run ekf.update_block on a copy of P with a random nominal state; compare everything with the dense oracle.
    Returns the largest error of P+ relative to its bound (in units of the bound)."""
    i0, m = UPDATES[kind]
    r = random_rvar(rng, kind, P) if r is None else r
    q0, Rq = random_attitude(rng)
    v0, p0, bg0, ba0 = (rng.normal(0.0, 0.5, 3) for _ in range(4))
    y = _residual(kind, rng, v0)
    want = dense_update(P, i0, m, r, y, Rq, lock)
    got = P.copy()
    q, v, p, bg, ba = q0.copy(), v0.copy(), p0.copy(), bg0.copy(), ba0.copy()
    nis = ekf.update_block(got, i0, m, r, y.copy(), q, v, p, bg, ba, lock, Rq)
    what = f"{kind} lock={lock} kappa={want['kappa']:.3g}"

    err = np.abs(got - want["P"])
    bad = np.argwhere(err > want["tol_P"])
    assert bad.size == 0, (f"{what}: P+ differs from the Joseph form at {bad[:5].tolist()}: "
                           f"{err[tuple(bad[0])]:.3e} > bound {want['tol_P'][tuple(bad[0])]:.3e}")
    np.testing.assert_array_equal(got, got.T)
    assert abs(nis - want["nis"]) <= want["tol_nis"], what
    # injection (SPEC 7.4): additive states get dx exactly as a float64 sum would, q gets exp([dth x]) R(q0)
    dx, tdx = want["dx"], want["tol_dx"]
    for name, new, old, sl in (("p", p, p0, slice(IP, IP + 3)), ("v", v, v0, slice(IV, IV + 3)),
                               ("bg", bg, bg0, slice(IBG, IBG + 3)), ("ba", ba, ba0, slice(IBA, IBA + 3))):
        expect = old + dx[sl]
        assert np.all(np.abs(new - expect) <= tdx[sl] + EPS * np.abs(expect)), f"{what}: injected {name}"
    R_want = Rotation.from_rotvec(dx[ITH:ITH + 3]).as_matrix() @ Rq
    R_got = Rotation.from_quat(np.r_[q[1:], q[0]]).as_matrix()   # scipy normalises; the norm is checked next
    assert abs(np.linalg.norm(q) - 1.0) <= 4 * EPS, what
    assert np.max(np.abs(R_got - R_want)) <= 32 * EPS + 2.0 * np.linalg.norm(tdx[ITH:ITH + 3]), f"{what}: q"
    return float(np.max(err / np.where(want["tol_P"] > 0, want["tol_P"], 1.0)))


CASES = [(kind, lock, bg, ba) for kind in UPDATES for lock in range(4) for bg, ba in BIAS_OPTIONS
         if not (kind == "aru" and not bg)]   # SPEC 7.2: the ARU runs only with the gyro-bias block on


@pytest.mark.parametrize("scale", sorted(SCALES))
@pytest.mark.parametrize("kind,lock,use_bg,use_ba", CASES)
def test_update_is_textbook_joseph(kind, lock, use_bg, use_ba, scale):
    rng = np.random.default_rng(_seed("update", kind, lock, use_bg, use_ba, scale))
    worst = 0.0
    for _ in range(15):
        P = random_cov(rng, use_bg, use_ba, SCALES[scale])
        worst = max(worst, _check_update(P, kind, lock, rng))
    print(f"{kind} lock={lock} {scale} bg={use_bg} ba={use_ba}: max error = {worst * C_UPDATE:.2f} eps kappa M")


def test_disabled_bias_block_stays_zero_through_updates():
    """SPEC 4: a disabled bias block never changes; ZUPT and heading updates leave its rows exactly zero."""
    rng = np.random.default_rng(7)
    for kind in ("zupt", "mag"):
        P = random_cov(rng, False, False, SCALES["unit"])
        i0, m = UPDATES[kind]
        r = random_rvar(rng, kind, P)
        q, Rq = random_attitude(rng)
        z = np.zeros(3)
        bg, ba = z.copy(), z.copy()
        ekf.update_block(P, i0, m, r, rng.normal(0, 0.1, m), q, z.copy(), z.copy(), bg, ba, 0, Rq)
        assert not P[IBG:].any() and not P[:, IBG:].any() and not bg.any() and not ba.any()


@pytest.mark.parametrize("kind", ["zupt", "aru"])
@pytest.mark.parametrize("rank", [1, 2])
def test_nearly_singular_innovation(kind, rank):
    """The observed 3x3 block of P nearly of rank 1 or 2 and a nearly noise-free measurement: cond2(S) >= 1e4. The
    update still meets the kappa-scaled bounds, and those still mean something (C_UPDATE eps kappa < 1e-3)."""
    rng = np.random.default_rng(_seed("singular", kind, rank))
    i0, m = UPDATES[kind]
    H = np.eye(NX)[i0:i0 + m]
    # rows of the factor differing by delta: eigenvalues ~ delta^2; kappa ~ 1/delta^4 (rank 1) or 1/delta^2 (rank 2)
    delta = 5e-3 if rank == 1 else 3e-5
    conds, kappas = [], []
    for lock in range(4):
        for _ in range(6):
            L = rng.standard_normal((NX, NX + 3))
            L[i0 + 2] = L[i0] + (L[i0 + 1] if rank == 2 else 0.0) + delta * rng.standard_normal(NX + 3)
            if rank == 1:
                L[i0 + 1] = L[i0] + delta * rng.standard_normal(NX + 3)
            P = L @ L.T / L.shape[1]
            P = 0.5 * (P + P.T)
            r = delta ** 2 * float(np.trace(H @ P @ H.T))
            _check_update(P, kind, lock, rng, r=r)
            S = H @ P @ H.T + r * np.eye(m)
            conds.append(np.linalg.cond(S))
            kappas.append(dense_update(P, i0, m, r, np.zeros(m), np.eye(3), 0)["kappa"])
    assert min(conds) > 1e4, "the case is meant to be nearly singular"
    assert C_UPDATE * EPS * max(kappas) < 1e-3, "the bound would allow anything"
    print(f"singular {kind} rank {rank}: cond2(S) {min(conds):.2g}..{max(conds):.2g}, kappa up to {max(kappas):.2g}")


# ---- the bounds are tight enough to catch a slip ------------------------------------------------------------------
def test_bounds_are_tight():
    """One wrong entry of F (each nonzero of A, changed by 1 %) or a Joseph form missing/mis-signing one term is far
    outside the bounds used above: the comparisons can fail."""
    rng = np.random.default_rng(11)
    _, R = random_attitude(rng)
    f_n = np.array([0.0, 0.0, G]) + rng.normal(0.0, 6.0, 3)
    P = random_cov(rng, True, True, SCALES["unit"])
    dt = 1e-3
    F = dense_F(R, f_n, dt)
    want = F @ P @ F.T
    tol = C_PREDICT * EPS * (np.abs(F) @ np.abs(P) @ np.abs(F).T)
    for i, j in np.argwhere(F - np.eye(NX) != 0):
        Fx = F.copy()
        Fx[i, j] *= 1.01
        assert np.max(np.abs(Fx @ P @ Fx.T - want) / tol) > 1e3, (i, j)
    i0, m = UPDATES["zupt"]
    r = 0.3 * float(np.trace(P[i0:i0 + m, i0:i0 + m]))   # a weak update: K R K^T is not negligible
    H = np.eye(NX)[i0:i0 + m]
    y = rng.normal(0, 0.1, m)
    for lock in range(4):
        ref = dense_update(P, i0, m, r, y, R, lock)
        K = constrain(P @ H.T @ np.linalg.inv(H @ P @ H.T + r * np.eye(m)), R, lock)
        A = np.eye(NX) - K @ H
        wrong = {"K R K^T left out": A @ P @ A.T, "K R K^T subtracted": A @ P @ A.T - r * K @ K.T,
                 "I + K H on the left": (np.eye(NX) + K @ H) @ P @ A.T + r * K @ K.T}
        if lock:   # the short form (I - K H) P equals the Joseph form only for the unconstrained gain
            wrong["short form with a constrained K"] = A @ P
        for name, Pw in wrong.items():
            assert np.max(np.abs(Pw - ref["P"]) / ref["tol_P"]) > 1e3, (lock, name)
