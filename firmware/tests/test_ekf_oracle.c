/* cmocka: dense oracle for the float32 EKF (reference/SPEC.md section 7; the Python twin is tests/test_ekf_oracle.py).
 *
 * ekf_predict works on blocks of F P F^T (upper triangle, mirrored) and ekf_update_block on an expanded, in-place
 * Joseph form. Both are compared here with the textbook dense formulas in double precision, written from the SPEC
 * text in plain loops: F = I + A dt with A[dp,dv] = I, A[dv,dth] = -[f_n x], A[dv,dba] = -R, A[dth,dbg] = -R;
 * P = F P F^T + Q; K = P H^T (H P H^T + r I)^-1 with the SPEC 7.1 gain constraints; P+ = (I - K H) P (I - K H)^T +
 * r K K^T; dx = K y injected per SPEC 7.4. Inputs are float32 (what the code sees), the oracle takes them exactly.
 * Random inputs come from a 64-bit LCG with platform-independent arithmetic (no rand(), no libm), so the host and
 * the Cortex-M4F in QEMU run the same cases.
 *
 * Tolerances: entrywise rounding bounds in units of FLT_EPSILON (the double oracle's own error is ~1e-9 of them):
 *   predict: C_PREDICT eps (|F| |P| |F|^T + Q), the magnitude of every term of the 15-term sums;
 *   update:  C_UPDATE eps kappa M, M = |P| + Kmag |HP| + (Kmag |HP|)^T + Kmag |S| Kmag^T, Kmag = |P H^T| |S^-1|,
 *            kappa = ||Sc||_F^m / |det Sc| of the equilibrated Sc = D^-1 S D^-1: the code's cofactor inverse loses
 *            ~eps kappa (its minors and det cancel down to the small eigenvalues; kappa = 1 for a scalar update);
 *            dx: C_UPDATE eps kappa Kmag |y| (+ the float rounding of the injection sum), NIS alike.
 * The largest observed ratio is printed per test; test_bounds_are_tight shows a slip is far outside the bounds. */
#include <float.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include <cmocka.h>

#include "ekf.h"

#define N         EKF_NX
#define EPS32     ((double)FLT_EPSILON)
#define C_PREDICT 64.0 /* two 15-term sums of products per entry, Q, mirroring */
#define C_UPDATE  64.0  /* cofactor inverse, K, <= 3-term sums of the Joseph form */

static const double G = 9.80665;
static const float SIG_ACC = 0.1f, SIG_GYRO = 1e-4f, SIG_BG = 3e-5f, SIG_BA = 1e-3f;
static const float DTS[] = {1e-4f, 1e-3f, 1e-2f, 0.1f, 1.0f};
/* log2 of the standard deviations: "unit" 0.5..2, "wide" 2^-24..2^10 (variances ~1e-15..1e6) */
static const int SCALES[2][2] = {{-1, 0}, {-24, 9}};

/* ---- platform-independent random numbers -------------------------------------------------------------------- */
typedef struct {
    uint64_t s;
} lcg_t;

static uint32_t lcg_u32(lcg_t *g)
{
    g->s = g->s * 6364136223846793005ULL + 1442695040888963407ULL; /* Knuth's MMIX LCG, high half */
    return (uint32_t)(g->s >> 32);
}
static double lcg_uniform(lcg_t *g) { return ((double)lcg_u32(g) + 0.5) * (1.0 / 4294967296.0); }
/* approximately standard normal: Irwin-Hall sum of 12 uniforms (exact arithmetic, no libm) */
static double lcg_normal(lcg_t *g)
{
    double s = -6.0;
    for (int i = 0; i < 12; i++) {
        s += lcg_uniform(g);
    }
    return s;
}
/* 2^k (1 + u), k uniform in lo..hi: scales over decades, exact everywhere (ldexp only shifts the exponent) */
static double lcg_scale(lcg_t *g, int lo, int hi)
{
    int k = lo + (int)(lcg_u32(g) % (uint32_t)(hi - lo + 1));
    return ldexp(1.0 + lcg_uniform(g), k);
}

/* ---- dense double helpers (row-major, flat) ------------------------------------------------------------------ */
static void mul(double *c, const double *a, const double *b, int n, int k, int m) /* c = a b: (n x k)(k x m) */
{
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < m; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++) {
                s += a[i * k + l] * b[l * m + j];
            }
            c[i * m + j] = s;
        }
    }
}
static void mul_bt(double *c, const double *a, const double *b, int n, int k, int m) /* c = a b^T, b: m x k */
{
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < m; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++) {
                s += a[i * k + l] * b[j * k + l];
            }
            c[i * m + j] = s;
        }
    }
}
static void absm(double *o, const double *a, int n)
{
    for (int i = 0; i < n; i++) {
        o[i] = fabs(a[i]);
    }
}
static void symmetrise(double *a)
{
    for (int i = 0; i < N; i++) {
        for (int j = i + 1; j < N; j++) {
            a[i * N + j] = a[j * N + i] = 0.5 * (a[i * N + j] + a[j * N + i]);
        }
    }
}
/* inverse of an m x m (m <= 3) by Gauss-Jordan with partial pivoting (not cofactors: independent of the code);
 * returns det */
static double gj_inverse(int m, const double *s, double *inv)
{
    double a[3][6];
    double det = 1.0;
    for (int i = 0; i < m; i++) {
        for (int j = 0; j < 2 * m; j++) {
            a[i][j] = j < m ? s[i * m + j] : (j - m == i ? 1.0 : 0.0);
        }
    }
    for (int c = 0; c < m; c++) {
        int p = c;
        for (int i = c + 1; i < m; i++) {
            if (fabs(a[i][c]) > fabs(a[p][c])) {
                p = i;
            }
        }
        if (p != c) {
            det = -det;
            for (int j = 0; j < 2 * m; j++) {
                double t = a[c][j];
                a[c][j] = a[p][j];
                a[p][j] = t;
            }
        }
        double piv = a[c][c];
        det *= piv;
        for (int j = 0; j < 2 * m; j++) {
            a[c][j] /= piv;
        }
        for (int i = 0; i < m; i++) {
            if (i == c) {
                continue;
            }
            double f = a[i][c];
            for (int j = 0; j < 2 * m; j++) {
                a[i][j] -= f * a[c][j];
            }
        }
    }
    for (int i = 0; i < m; i++) {
        for (int j = 0; j < m; j++) {
            inv[i * m + j] = a[i][m + j];
        }
    }
    return det;
}

/* ---- the SPEC, densely --------------------------------------------------------------------------------------- */
/* F = I + A dt (SPEC 7 Predict) from the float inputs the code gets */
static void dense_F(double *F, const float r[9], const float f[3], float dt)
{
    double A[N * N] = {0};
    const double fn[3] = {f[0], f[1], f[2]};
    const double sk[3][3] = {{0.0, -fn[2], fn[1]}, {fn[2], 0.0, -fn[0]}, {-fn[1], fn[0], 0.0}}; /* [f_n x] */
    for (int i = 0; i < 3; i++) {
        A[(EKF_IP + i) * N + EKF_IV + i] = 1.0;
        for (int j = 0; j < 3; j++) {
            A[(EKF_IV + i) * N + EKF_ITH + j] = -sk[i][j];
            A[(EKF_IV + i) * N + EKF_IBA + j] = -(double)r[3 * i + j];
            A[(EKF_ITH + i) * N + EKF_IBG + j] = -(double)r[3 * i + j];
        }
    }
    for (int i = 0; i < N * N; i++) {
        F[i] = (i % (N + 1) == 0 ? 1.0 : 0.0) + A[i] * (double)dt;
    }
}

/* Q diagonal (SPEC 7): dv sigma_acc^2 dt, dth sigma_gyro^2 dt, bias random walks (0 when the block is off) */
static void spec_Q(double q[N], float dt, int use_bg, int use_ba)
{
    for (int i = 0; i < 3; i++) {
        q[EKF_IP + i] = 0.0;
        q[EKF_IV + i] = (double)SIG_ACC * (double)SIG_ACC * (double)dt;
        q[EKF_ITH + i] = (double)SIG_GYRO * (double)SIG_GYRO * (double)dt;
        q[EKF_IBG + i] = use_bg ? (double)SIG_BG * (double)SIG_BG * (double)dt : 0.0;
        q[EKF_IBA + i] = use_ba ? (double)SIG_BA * (double)SIG_BA * (double)dt : 0.0;
    }
}

static ekf_cfg_t cfg(int use_bg, int use_ba)
{
    ekf_cfg_t c = {.p0_pos = 0.01f,
                   .p0_vel = 0.02f,
                   .p0_att = 0.003f,
                   .p0_yaw = 0.05f,
                   .p0_bg = 1e-4f,
                   .p0_ba = 0.05f,
                   .acc_psd = SIG_ACC,
                   .gyro_psd = SIG_GYRO,
                   .bg_rw = SIG_BG,
                   .ba_rw = SIG_BA,
                   .use_bg = (uint8_t)use_bg,
                   .use_ba = (uint8_t)use_ba};
    return c;
}

/* rotation matrix of a (not necessarily unit) quaternion, normalised in double (SPEC 0) */
static void rot_of_quat(double R[9], const float qf[4])
{
    double q[4] = {qf[0], qf[1], qf[2], qf[3]};
    double n = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    double w = q[0] / n, x = q[1] / n, y = q[2] / n, z = q[3] / n;
    const double o[9] = {1 - 2 * (y * y + z * z), 2 * (x * y - w * z),     2 * (x * z + w * y),
                         2 * (x * y + w * z),     1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                         2 * (x * z - w * y),     2 * (y * z + w * x),     1 - 2 * (x * x + y * y)};
    memcpy(R, o, sizeof o);
}

/* exp([phi x]) by Rodrigues' formula */
static void rot_exp(double E[9], const double phi[3])
{
    double th = sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]);
    double a = th < 1e-12 ? 1.0 : sin(th) / th, b = th < 1e-12 ? 0.5 : (1.0 - cos(th)) / (th * th);
    const double K[9] = {0.0, -phi[2], phi[1], phi[2], 0.0, -phi[0], -phi[1], phi[0], 0.0};
    double K2[9];
    mul(K2, K, K, 3, 3, 3);
    for (int i = 0; i < 9; i++) {
        E[i] = (i % 4 == 0 ? 1.0 : 0.0) + a * K[i] + b * K2[i];
    }
}

/* a random unit quaternion (float) and R(q) rounded to float: the attitude the code is given */
static void random_attitude(lcg_t *g, float q[4], float r[9])
{
    double d[4], n = 0.0, R[9];
    for (int i = 0; i < 4; i++) {
        d[i] = lcg_normal(g);
        n += d[i] * d[i];
    }
    for (int i = 0; i < 4; i++) {
        q[i] = (float)(d[i] / sqrt(n));
    }
    rot_of_quat(R, q);
    for (int i = 0; i < 9; i++) {
        r[i] = (float)R[i];
    }
}

/* P = D (L L^T / 18) D from a random 15 x 18 factor L, D = random scales; a disabled bias block is zero (SPEC 4).
 * Rounded to float entrywise (stays exactly symmetric). */
static void random_cov(lcg_t *g, int use_bg, int use_ba, const int scale[2], float P[N][N])
{
    static double L[N][N + 3];
    double D[N];
    for (int i = 0; i < N; i++) {
        D[i] = lcg_scale(g, scale[0], scale[1]);
        for (int k = 0; k < N + 3; k++) {
            L[i][k] = lcg_normal(g);
        }
    }
    for (int i = 0; i < N; i++) {
        for (int j = 0; j <= i; j++) {
            double s = 0.0;
            for (int k = 0; k < N + 3; k++) {
                s += L[i][k] * L[j][k];
            }
            int off = (!use_bg && ((i >= EKF_IBG && i < EKF_IBG + 3) || (j >= EKF_IBG && j < EKF_IBG + 3))) ||
                      (!use_ba && (i >= EKF_IBA || j >= EKF_IBA));
            P[i][j] = P[j][i] = off ? 0.0f : (float)(D[i] * D[j] * s / (double)(N + 3));
        }
    }
}

/* disabled bias blocks: rows and columns exactly zero */
static void assert_blocks_zero(const float P[N][N], int use_bg, int use_ba)
{
    for (int b = 0; b < 2; b++) {
        int i0 = b ? EKF_IBA : EKF_IBG;
        if (b ? use_ba : use_bg) {
            continue;
        }
        for (int i = i0; i < i0 + 3; i++) {
            for (int j = 0; j < N; j++) {
                assert_true(P[i][j] == 0.0f && P[j][i] == 0.0f);
            }
        }
    }
}

/* entrywise |got - want| <= tol; returns the largest |got - want| / tol */
static double compare(const char *what, const float got[N][N], const double *want, const double *tol)
{
    double worst = 0.0;
    for (int i = 0; i < N; i++) {
        for (int j = 0; j < N; j++) {
            double e = fabs((double)got[i][j] - want[i * N + j]), t = tol[i * N + j];
            if (!(e <= t)) {
                print_error("%s: P[%d][%d] = %.9g, dense %.9g: |diff| %.3g > bound %.3g\n", what, i, j,
                            (double)got[i][j], want[i * N + j], e, t);
                fail();
            }
            if (t > 0.0 && e / t > worst) {
                worst = e / t;
            }
        }
    }
    for (int i = 0; i < N; i++) {
        for (int j = 0; j < i; j++) {
            assert_true(got[i][j] == got[j][i]);
        }
    }
    return worst;
}

/* ---- predict ------------------------------------------------------------------------------------------------- */
static struct {
    double P[N * N], F[N * N], T[N * N], want[N * N], tol[N * N];
} W; /* static work space: the on-target stack is 24 KiB */

/* dense oracle of predict: want = F P F^T + Q symmetrised, tol = C_PREDICT eps (|F||P||F|^T + Q) */
static void dense_predict(const float P[N][N], const float r[9], const float f_n[3], float dt, const double q[N])
{
    for (int i = 0; i < N * N; i++) {
        W.P[i] = (double)P[i / N][i % N];
    }
    dense_F(W.F, r, f_n, dt);
    mul(W.T, W.F, W.P, N, N, N);
    mul_bt(W.want, W.T, W.F, N, N, N);
    for (int i = 0; i < N; i++) {
        W.want[i * N + i] += q[i];
    }
    symmetrise(W.want);
    absm(W.F, W.F, N * N);
    absm(W.P, W.P, N * N);
    mul(W.T, W.F, W.P, N, N, N);
    mul_bt(W.tol, W.T, W.F, N, N, N);
    for (int i = 0; i < N; i++) {
        W.tol[i * N + i] += q[i];
    }
    for (int i = 0; i < N * N; i++) {
        W.tol[i] *= C_PREDICT * EPS32;
    }
}

static void test_init_is_spec(void **state)
{
    (void)state;
    for (int opt = 0; opt < 4; opt++) {
        int use_bg = opt & 1, use_ba = opt >> 1;
        ekf_cfg_t c = cfg(use_bg, use_ba);
        ekf_t e;
        ekf_init(&e, &c, 1e-3f);
        double q[N];
        spec_Q(q, 1e-3f, use_bg, use_ba);
        const float sd[N] = {c.p0_pos,
                             c.p0_pos,
                             c.p0_pos,
                             c.p0_vel,
                             c.p0_vel,
                             c.p0_vel,
                             c.p0_att,
                             c.p0_att,
                             c.p0_yaw,
                             use_bg ? c.p0_bg : 0.0f,
                             use_bg ? c.p0_bg : 0.0f,
                             use_bg ? c.p0_bg : 0.0f,
                             use_ba ? c.p0_ba : 0.0f,
                             use_ba ? c.p0_ba : 0.0f,
                             use_ba ? c.p0_ba : 0.0f};
        for (int i = 0; i < N; i++) {
            assert_true(fabs((double)e.qdiag[i] - q[i]) <= 2.0 * EPS32 * q[i]);
            for (int j = 0; j < N; j++) {
                double want = i == j ? (double)sd[i] * (double)sd[i] : 0.0;
                assert_true(fabs((double)e.P[i][j] - want) <= EPS32 * want);
            }
        }
    }
}

static void test_predict_is_dense_F_P_Ft_plus_Q(void **state)
{
    (void)state;
    lcg_t g = {12345u};
    double worst = 0.0;
    for (int opt = 0; opt < 4; opt++) {
        for (int sc = 0; sc < 2; sc++) {
            for (unsigned d = 0; d < sizeof DTS / sizeof DTS[0]; d++) {
                for (int trial = 0; trial < 2; trial++) {
                    int use_bg = opt & 1, use_ba = opt >> 1;
                    ekf_cfg_t c = cfg(use_bg, use_ba);
                    ekf_t e;
                    ekf_init(&e, &c, DTS[d]);
                    float qn[4], r[9], f_n[3];
                    random_attitude(&g, qn, r);
                    for (int i = 0; i < 3; i++) {
                        f_n[i] = (float)((i == 2 ? G : 0.0) + 6.0 * lcg_normal(&g));
                    }
                    random_cov(&g, use_bg, use_ba, SCALES[sc], e.P);
                    double q[N];
                    spec_Q(q, DTS[d], use_bg, use_ba);
                    dense_predict((const float (*)[N])e.P, r, f_n, DTS[d], q);
                    ekf_predict(&e, r, f_n, DTS[d]);
                    double w = compare("predict", (const float (*)[N])e.P, W.want, W.tol);
                    if (w > worst) {
                        worst = w;
                    }
                    assert_blocks_zero((const float (*)[N])e.P, use_bg, use_ba);
                }
            }
        }
    }
    print_message("predict: max error %.2f eps x magnitude (bound %.0f)\n", worst * C_PREDICT, C_PREDICT);
}

/* ---- updates ------------------------------------------------------------------------------------------------- */
enum { ZUPT, ARU, MAG, N_KINDS };
static const struct {
    const char *name;
    int i0, m;
    float r; /* default measurement variance (SPEC 7.1-7.3 orders of magnitude) */
} UPD[N_KINDS] = {{"zupt", EKF_IV, 3, 4e-4f}, {"aru", EKF_IBG, 3, 2.5e-5f}, {"mag", EKF_ITH + 2, 1, 2.7e-3f}};

typedef struct {
    double dx[N], tol_dx[N], nis, tol_nis, kappa;
} oracle_t;

static struct {
    double P[N * N], A[N * N], T[N * N], want[N * N], tol[N * N];
} U;

/* K = P H^T S^-1 with the SPEC 7.1 constraints (bit0: K[dth_z] = 0, K[dbg] -= u u^T K[dbg]; bit1: K[dbg] = 0),
 * u = R^T e_z = the third row of r; and its magnitude bound Kmag = |P H^T| |S^-1| (+ |u||u|^T |Kmag[dbg]|) */
static void oracle_gain(int i0, int m, const double *Si, const float r[9], int lock, double K[N][3], double Km[N][3])
{
    const double u[3] = {r[6], r[7], r[8]};
    for (int i = 0; i < N; i++) {
        for (int b = 0; b < m; b++) {
            K[i][b] = Km[i][b] = 0.0;
            for (int a = 0; a < m; a++) {
                K[i][b] += U.P[i * N + i0 + a] * Si[a * m + b];
                Km[i][b] += fabs(U.P[i * N + i0 + a]) * fabs(Si[a * m + b]);
            }
        }
    }
    for (int b = 0; b < m; b++) {
        if (lock & EKF_LOCK_YAW) {
            K[EKF_ITH + 2][b] = 0.0;
            double d = 0.0, dm = 0.0;
            for (int i = 0; i < 3; i++) {
                d += u[i] * K[EKF_IBG + i][b];
                dm += fabs(u[i]) * Km[EKF_IBG + i][b];
            }
            for (int i = 0; i < 3; i++) {
                K[EKF_IBG + i][b] -= u[i] * d;
                Km[EKF_IBG + i][b] += fabs(u[i]) * dm;
            }
        }
        if (lock & EKF_LOCK_BG) {
            for (int i = 0; i < 3; i++) {
                K[EKF_IBG + i][b] = 0.0;
            }
        }
    }
}

/* textbook update of U.P: U.want = Joseph form, U.tol its bound, o = dx, NIS, kappa and their bounds */
static void dense_update(int i0, int m, float rvar, const float *y, const float r[9], int lock, oracle_t *o)
{
    double S[9] = {0}, Sc[9] = {0}, Sci[9] = {0}, Si[9] = {0}, d[3] = {0}, K[N][3], Km[N][3];
    const double rv = rvar;
    for (int a = 0; a < m; a++) {
        for (int b = 0; b < m; b++) {
            S[a * m + b] = U.P[(i0 + a) * N + i0 + b] + (a == b ? rv : 0.0);
        }
    }
    for (int a = 0; a < m; a++) {
        d[a] = sqrt(S[a * m + a]);
    }
    double fro = 0.0;
    for (int a = 0; a < m * m; a++) {
        Sc[a] = S[a] / (d[a / m] * d[a % m]);
        fro += Sc[a] * Sc[a];
    }
    double det = gj_inverse(m, Sc, Sci);
    o->kappa = pow(sqrt(fro), m) / fabs(det);
    for (int a = 0; a < m * m; a++) {
        Si[a] = Sci[a] / (d[a / m] * d[a % m]);
    }
    oracle_gain(i0, m, Si, r, lock, K, Km);
    /* A = I - K H; want = A P A^T + r K K^T */
    for (int i = 0; i < N * N; i++) {
        U.A[i] = i % (N + 1) == 0 ? 1.0 : 0.0;
    }
    for (int i = 0; i < N; i++) {
        for (int a = 0; a < m; a++) {
            U.A[i * N + i0 + a] -= K[i][a];
        }
    }
    mul(U.T, U.A, U.P, N, N, N);
    mul_bt(U.want, U.T, U.A, N, N, N);
    for (int i = 0; i < N; i++) {
        for (int j = 0; j < N; j++) {
            for (int a = 0; a < m; a++) {
                U.want[i * N + j] += rv * K[i][a] * K[j][a];
            }
        }
    }
    symmetrise(U.want);
    /* M = |P| + Kmag |HP| + (Kmag |HP|)^T + Kmag |S| Kmag^T */
    double scale = C_UPDATE * EPS32 * o->kappa;
    for (int i = 0; i < N; i++) {
        for (int j = 0; j < N; j++) {
            double s = fabs(U.P[i * N + j]);
            for (int a = 0; a < m; a++) {
                s += Km[i][a] * fabs(U.P[(i0 + a) * N + j]) + Km[j][a] * fabs(U.P[(i0 + a) * N + i]);
                for (int b = 0; b < m; b++) {
                    s += Km[i][a] * fabs(S[a * m + b]) * Km[j][b];
                }
            }
            U.tol[i * N + j] = scale * s;
        }
    }
    o->nis = o->tol_nis = 0.0;
    for (int a = 0; a < m; a++) {
        for (int b = 0; b < m; b++) {
            o->nis += (double)y[a] * Si[a * m + b] * (double)y[b];
            o->tol_nis += scale * fabs((double)y[a] * Si[a * m + b] * (double)y[b]);
        }
    }
    for (int i = 0; i < N; i++) {
        o->dx[i] = o->tol_dx[i] = 0.0;
        for (int a = 0; a < m; a++) {
            o->dx[i] += K[i][a] * (double)y[a];
            o->tol_dx[i] += scale * Km[i][a] * fabs((double)y[a]);
        }
    }
}

static void near(const char *what, int i, double got, double want, double tol)
{
    if (!(fabs(got - want) <= tol)) {
        print_error("%s[%d]: got %.9g, dense %.9g: |diff| %.3g > bound %.3g\n", what, i, got, want, fabs(got - want),
                    tol);
        fail();
    }
}

/* SPEC 7.4 injection: p, v, b += dx (p is a compensated sum: hi + lo - p0 is exactly the dx the code added),
 * R(q) = exp([dth x]) R(q0) */
static void check_injection(const oracle_t *o, const ins_state_t *ins, const float p0[3], const float v0[3],
                            const float q0[4], const float bg[6], const float ba[6])
{
    for (int i = 0; i < 3; i++) {
        double dp = ((double)ins->p[i].hi - (double)p0[i]) + (double)ins->p[i].lo; /* exact difference first */
        near("p", i, dp, o->dx[EKF_IP + i], o->tol_dx[EKF_IP + i]);
        const struct {
            const char *n;
            float now, before;
            int k;
        } add[3] = {{"v", ins->v[i], v0[i], EKF_IV + i},
                    {"bg", bg[i], bg[3 + i], EKF_IBG + i},
                    {"ba", ba[i], ba[3 + i], EKF_IBA + i}};
        for (int a = 0; a < 3; a++) {
            double want = (double)add[a].before + o->dx[add[a].k];
            near(add[a].n, i, (double)add[a].now, want, o->tol_dx[add[a].k] + EPS32 * fabs(want));
        }
    }
    double R0[9], E[9], Rw[9], Rg[9], tth = 0.0;
    rot_of_quat(R0, q0);
    rot_exp(E, &o->dx[EKF_ITH]);
    mul(Rw, E, R0, 3, 3, 3);
    rot_of_quat(Rg, ins->q);
    for (int i = 0; i < 3; i++) {
        tth += o->tol_dx[EKF_ITH + i];
    }
    for (int i = 0; i < 9; i++) {
        near("R(q)", i, Rg[i], Rw[i], 16.0 * EPS32 + 2.0 * tth);
    }
    double n2 = 0.0;
    for (int i = 0; i < 4; i++) {
        n2 += (double)ins->q[i] * (double)ins->q[i];
    }
    near("|q|", 0, sqrt(n2), 1.0, 4.0 * EPS32);
}

/* one update of P (copied) with a random attitude, nominal state and residual; everything against the oracle.
 * Returns the largest error of P+ in units of its bound. */
static double check_update(lcg_t *g, int kind, int lock, const float P[N][N], float rvar, double *kappa)
{
    const int i0 = UPD[kind].i0, m = UPD[kind].m;
    ekf_t e;
    memcpy(e.P, P, sizeof e.P);
    memset(e.qdiag, 0, sizeof e.qdiag);
    float q0[4], r[9], p0[3], v0[3], bg[6], ba[6], y[3];
    random_attitude(g, q0, r);
    ins_state_t ins;
    memcpy(ins.q, q0, sizeof q0);
    for (int i = 0; i < 3; i++) {
        p0[i] = (float)(0.5 * lcg_normal(g));
        v0[i] = (float)(0.5 * lcg_normal(g));
        bg[i] = bg[3 + i] = (float)(0.01 * lcg_normal(g));
        ba[i] = ba[3 + i] = (float)(0.1 * lcg_normal(g));
        ksum_set(&ins.p[i], p0[i]);
        ins.v[i] = v0[i];
        ins.f_n[i] = 0.0f;
    }
    for (int a = 0; a < m; a++) { /* SPEC: ZUPT y = -v, ARU y = w - b_g, heading y = wrap(yaw_m - yaw) */
        y[a] = kind == ZUPT  ? -v0[a]
               : kind == ARU ? (float)(0.01 * lcg_normal(g))
                             : (float)(3.14159265358979 * (2.0 * lcg_uniform(g) - 1.0));
    }
    for (int i = 0; i < N * N; i++) {
        U.P[i] = (double)P[i / N][i % N];
    }
    oracle_t o;
    dense_update(i0, m, rvar, y, r, lock, &o);
    ekf_nominal_t nom = {&ins, bg, ba};
    float nis = ekf_update_block(&e, i0, m, rvar, y, &nom, lock, r);
    double worst = compare(UPD[kind].name, (const float (*)[N])e.P, U.want, U.tol);
    near("nis", 0, (double)nis, o.nis, o.tol_nis + EPS32 * o.nis);
    check_injection(&o, &ins, p0, v0, q0, bg, ba);
    if (kappa) {
        *kappa = o.kappa;
    }
    return worst;
}

/* r from 1e-3 to 8 x the mean prior variance of the observed states: strong and weak updates (a weak one makes
 * r K K^T matter) */
static float random_rvar(lcg_t *g, int kind, const float P[N][N])
{
    double tr = 0.0;
    for (int a = 0; a < UPD[kind].m; a++) {
        tr += (double)P[UPD[kind].i0 + a][UPD[kind].i0 + a];
    }
    return (float)(tr / UPD[kind].m * lcg_scale(g, -10, 2));
}

static void test_update_is_textbook_joseph(void **state)
{
    (void)state;
    lcg_t g = {777u};
    static float P[N][N];
    for (int kind = 0; kind < N_KINDS; kind++) {
        double worst = 0.0;
        for (int lock = 0; lock < 4; lock++) {
            for (int opt = 0; opt < 4; opt++) {
                for (int sc = 0; sc < 2; sc++) {
                    for (int trial = 0; trial < 3; trial++) {
                        int use_bg = opt & 1, use_ba = opt >> 1;
                        if (kind == ARU && !use_bg) {
                            continue; /* SPEC 7.2: ARU only with the gyro-bias block */
                        }
                        random_cov(&g, use_bg, use_ba, SCALES[sc], P);
                        double w = check_update(&g, kind, lock, (const float (*)[N])P, random_rvar(&g, kind, P), NULL);
                        if (w > worst) {
                            worst = w;
                        }
                    }
                }
            }
        }
        print_message("%s: max error %.2f eps kappa M (bound %.0f)\n", UPD[kind].name, worst * C_UPDATE, C_UPDATE);
    }
}

/* a disabled bias block never changes (SPEC 4): ZUPT and heading updates keep its rows exactly zero */
static void test_disabled_bias_block_stays_zero(void **state)
{
    (void)state;
    lcg_t g = {99u};
    static float P[N][N];
    for (int kind = 0; kind < N_KINDS; kind += 2) {
        random_cov(&g, 0, 0, SCALES[0], P);
        float q[4], r[9], bg[3] = {0}, ba[3] = {0}, y[3] = {0.1f, -0.2f, 0.05f};
        random_attitude(&g, q, r);
        ins_state_t ins;
        memset(&ins, 0, sizeof ins);
        memcpy(ins.q, q, sizeof q);
        ekf_nominal_t nom = {&ins, bg, ba};
        ekf_t e;
        memcpy(e.P, P, sizeof e.P);
        ekf_update_block(&e, UPD[kind].i0, UPD[kind].m, UPD[kind].r, y, &nom, 0, r);
        assert_blocks_zero((const float (*)[N])e.P, 0, 0);
        for (int i = 0; i < 3; i++) {
            assert_true(bg[i] == 0.0f && ba[i] == 0.0f);
        }
    }
}

/* nearly singular S: the observed block of P nearly rank 2 (cond2(S) ~1e3) or rank 1 (cond2 only ~40, but two
 * small eigenvalues: the cofactor inverse's weak case), r ~ the small eigenvalues. kappa >= 1e3 is as far as float32
 * allows a meaningful check: the bound scales with kappa and still means something (C_UPDATE eps kappa < 5 %). */
static void test_update_nearly_singular(void **state)
{
    (void)state;
    lcg_t g = {4242u};
    static float P[N][N];
    static double L[N][N + 3];
    for (int kind = ZUPT; kind <= ARU; kind++) {
        for (int rank = 1; rank <= 2; rank++) {
            const int i0 = UPD[kind].i0;
            const double delta = rank == 1 ? 0.15 : 0.03; /* eigenvalues ~delta^2: kappa ~ delta^-4 / delta^-2 */
            double kmax = 0.0, worst = 0.0;
            for (int lock = 0; lock < 4; lock++) {
                for (int trial = 0; trial < 3; trial++) {
                    for (int i = 0; i < N; i++) {
                        for (int k = 0; k < N + 3; k++) {
                            L[i][k] = lcg_normal(&g);
                        }
                    }
                    for (int k = 0; k < N + 3; k++) {
                        L[i0 + 2][k] = L[i0][k] + (rank == 2 ? L[i0 + 1][k] : 0.0) + delta * lcg_normal(&g);
                        if (rank == 1) {
                            L[i0 + 1][k] = L[i0][k] + delta * lcg_normal(&g);
                        }
                    }
                    double tr = 0.0;
                    for (int i = 0; i < N; i++) {
                        for (int j = 0; j <= i; j++) {
                            double s = 0.0;
                            for (int k = 0; k < N + 3; k++) {
                                s += L[i][k] * L[j][k];
                            }
                            P[i][j] = P[j][i] = (float)(s / (double)(N + 3));
                        }
                    }
                    for (int a = 0; a < 3; a++) {
                        tr += (double)P[i0 + a][i0 + a];
                    }
                    double kappa,
                        w = check_update(&g, kind, lock, (const float (*)[N])P, (float)(delta * delta * tr), &kappa);
                    if (kappa > kmax) {
                        kmax = kappa;
                    }
                    if (w > worst) {
                        worst = w;
                    }
                }
            }
            print_message("singular %s rank %d: kappa up to %.3g, max error %.3g eps kappa M\n", UPD[kind].name, rank,
                          kmax, worst * C_UPDATE);
            assert_true(kmax > 1e3);                     /* the case is nearly singular */
            assert_true(C_UPDATE * EPS32 * kmax < 0.05); /* and the bound still means something */
        }
    }
}

/* ---- the float32 bounds are tight enough to catch a slip --------------------------------------------------- */
static double max_ratio(const double *a, const double *b, const double *tol)
{
    double w = 0.0;
    for (int i = 0; i < N * N; i++) {
        if (tol[i] > 0.0 && fabs(a[i] - b[i]) / tol[i] > w) {
            w = fabs(a[i] - b[i]) / tol[i];
        }
    }
    return w;
}

static void test_bounds_are_tight(void **state)
{
    (void)state;
    lcg_t g = {31337u};
    static float P[N][N];
    float qn[4], r[9], f_n[3] = {1.5f, -2.0f, 9.5f};
    random_attitude(&g, qn, r);
    random_cov(&g, 1, 1, SCALES[0], P);
    double q[N], ref[N * N];
    const float dt = 0.01f;
    spec_Q(q, dt, 1, 1);
    /* predict: each nonzero entry of A (entries ~1, [f_n x] ~10) off by 0.01 (at dt = 0.01: F off by 1e-4) */
    double F0[N * N];
    dense_predict((const float (*)[N])P, r, f_n, dt, q);
    memcpy(ref, W.want, sizeof ref);
    dense_F(F0, r, f_n, dt);
    double mag[N * N];
    memcpy(mag, W.tol, sizeof mag);
    int n_checked = 0;
    double wmin = INFINITY;
    for (int k = 0; k < N * N; k++) {
        double a = F0[k] - (k % (N + 1) == 0 ? 1.0 : 0.0);
        if (a == 0.0) {
            continue;
        }
        memcpy(W.F, F0, sizeof F0);
        W.F[k] += 0.01 * (double)dt;
        for (int i = 0; i < N * N; i++) {
            W.P[i] = (double)P[i / N][i % N];
        }
        mul(W.T, W.F, W.P, N, N, N);
        mul_bt(W.want, W.T, W.F, N, N, N);
        for (int i = 0; i < N; i++) {
            W.want[i * N + i] += q[i];
        }
        double w = max_ratio(W.want, ref, mag);
        if (!(w > 10.0)) {
            fail_msg("F[%d][%d] off by 0.01 dt is only %.3g x the bound", k / N, k % N, w);
        }
        if (w < wmin) {
            wmin = w;
        }
        n_checked++;
    }
    assert_int_equal(n_checked, 3 + 6 + 9 + 9); /* I dt, [f_n x] dt (6 nonzeros), R dt twice */
    print_message("a slip of 0.01 dt in one entry of F: >= %.3g x the bound\n", wmin);
    /* update: the Joseph form with one term dropped or mis-signed, and the short form with a constrained gain */
    const int i0 = EKF_IV;
    const float rv = 0.3f * (P[i0][i0] + P[i0 + 1][i0 + 1] + P[i0 + 2][i0 + 2]), y[3] = {0.1f, -0.05f, 0.02f};
    for (int lock = 0; lock < 4; lock++) {
        for (int i = 0; i < N * N; i++) {
            U.P[i] = (double)P[i / N][i % N];
        }
        oracle_t o;
        dense_update(i0, 3, rv, y, r, lock, &o);
        double APAt[N * N], KKt[N * N] = {0}, AP[N * N];
        mul(U.T, U.A, U.P, N, N, N);
        memcpy(AP, U.T, sizeof AP);
        mul_bt(APAt, U.T, U.A, N, N, N);
        for (int i = 0; i < N; i++) {
            for (int j = 0; j < N; j++) {
                for (int a = 0; a < 3; a++) {
                    KKt[i * N + j] += (double)rv * U.A[i * N + i0 + a] * U.A[j * N + i0 + a];
                }
            }
        }
        double wrong[N * N];
        assert_true(max_ratio(APAt, U.want, U.tol) > 10.0); /* K R K^T left out */
        for (int i = 0; i < N * N; i++) {
            wrong[i] = APAt[i] - KKt[i];
        }
        assert_true(max_ratio(wrong, U.want, U.tol) > 10.0); /* K R K^T subtracted */
        if (lock) {
            assert_true(max_ratio(AP, U.want, U.tol) > 10.0); /* (I - K H) P: only for the optimal K */
        }
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_init_is_spec),
        cmocka_unit_test(test_predict_is_dense_F_P_Ft_plus_Q),
        cmocka_unit_test(test_update_is_textbook_joseph),
        cmocka_unit_test(test_disabled_bias_block_stays_zero),
        cmocka_unit_test(test_update_nearly_singular),
        cmocka_unit_test(test_bounds_are_tight),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
