/* ekf.c - error-state EKF predict / block updates / injection (reference/SPEC.md 7; mirrors reference/ekf.py). */
#include "ekf.h"

void ekf_init(ekf_t *e, const ekf_cfg_t *c, float dt)
{
    for (int r = 0; r < EKF_NX; r++) {
        e->qdiag[r] = 0.0f;
        for (int k = 0; k < EKF_NX; k++) {
            e->P[r][k] = 0.0f;
        }
    }
    for (int i = 0; i < 3; i++) {
        e->P[EKF_IP + i][EKF_IP + i] = c->p0_pos * c->p0_pos;
        e->P[EKF_IV + i][EKF_IV + i] = c->p0_vel * c->p0_vel;
        e->P[EKF_IBG + i][EKF_IBG + i] = c->use_bg ? c->p0_bg * c->p0_bg : 0.0f;
        e->P[EKF_IBA + i][EKF_IBA + i] = c->use_ba ? c->p0_ba * c->p0_ba : 0.0f;
        e->qdiag[EKF_IV + i] = c->acc_psd * c->acc_psd * dt;
        e->qdiag[EKF_ITH + i] = c->gyro_psd * c->gyro_psd * dt;
        e->qdiag[EKF_IBG + i] = c->use_bg ? c->bg_rw * c->bg_rw * dt : 0.0f;
        e->qdiag[EKF_IBA + i] = c->use_ba ? c->ba_rw * c->ba_rw * dt : 0.0f;
    }
    e->P[EKF_ITH][EKF_ITH] = c->p0_att * c->p0_att;
    e->P[EKF_ITH + 1][EKF_ITH + 1] = c->p0_att * c->p0_att;
    e->P[EKF_ITH + 2][EKF_ITH + 2] = c->p0_yaw * c->p0_yaw;
}

/* [f x] row i applied to the attitude block of column/row vector x (x[0..2] = dth entries). */
static inline float skew_row(const float f[3], int i, float x0, float x1, float x2)
{
    if (i == 0) {
        return -f[2] * x1 + f[1] * x2;
    }
    if (i == 1) {
        return f[2] * x0 - f[0] * x2;
    }
    return -f[1] * x0 + f[0] * x1;
}

void ekf_predict(ekf_t *e, const float r[9], const float f_n[3], float dt)
{
    /* F = I + dt A with A nonzero only in the dp, dv, dth rows (dp <- dv, dv <- -[f x] dth - R dba,
     * dth <- -R dbg), so F P F^T + Q is done by blocks: FP differs from P in rows 0..8 only, and of
     * (FP) F^T only the upper triangle is computed, then mirrored (P stays exactly symmetric). */
    float FP[9][EKF_NX];
    float (*P)[EKF_NX] = e->P;
    /* Only the FP entries the upper triangle below reads: rows 3..5 from column 3 on, rows 6..8 from column 6 on. */
    for (int c = 0; c < EKF_NX; c++) {
        for (int i = 0; i < 3; i++) {
            FP[EKF_IP + i][c] = P[EKF_IP + i][c] + dt * P[EKF_IV + i][c];
            if (c < EKF_IV) {
                continue;
            }
            float s = skew_row(f_n, i, P[EKF_ITH][c], P[EKF_ITH + 1][c], P[EKF_ITH + 2][c]);
            float s2 = r[3 * i] * P[EKF_IBA][c] + r[3 * i + 1] * P[EKF_IBA + 1][c] + r[3 * i + 2] * P[EKF_IBA + 2][c];
            FP[EKF_IV + i][c] = P[EKF_IV + i][c] + dt * (-s - s2);
            if (c < EKF_ITH) {
                continue;
            }
            float s3 = r[3 * i] * P[EKF_IBG][c] + r[3 * i + 1] * P[EKF_IBG + 1][c] + r[3 * i + 2] * P[EKF_IBG + 2][c];
            FP[EKF_ITH + i][c] = P[EKF_ITH + i][c] - dt * s3;
        }
    }
    /* (F P) F^T, upper triangle: row a of FP with the column operations of F^T on columns c >= a.
     * Rows 9..14 of FP are rows of P and the bias columns of F^T are identity: that block is unchanged. */
    for (int a = 0; a < 9; a++) {
        const float *x = FP[a];
        float *o = P[a];
        for (int i = 0; i < 3; i++) {
            if (EKF_IP + i >= a) {
                o[EKF_IP + i] = x[EKF_IP + i] + dt * x[EKF_IV + i];
            }
            if (EKF_IV + i >= a) {
                float s = skew_row(f_n, i, x[EKF_ITH], x[EKF_ITH + 1], x[EKF_ITH + 2]);
                float s2 = r[3 * i] * x[EKF_IBA] + r[3 * i + 1] * x[EKF_IBA + 1] + r[3 * i + 2] * x[EKF_IBA + 2];
                o[EKF_IV + i] = x[EKF_IV + i] + dt * (-s - s2);
            }
            if (EKF_ITH + i >= a) {
                float s3 = r[3 * i] * x[EKF_IBG] + r[3 * i + 1] * x[EKF_IBG + 1] + r[3 * i + 2] * x[EKF_IBG + 2];
                o[EKF_ITH + i] = x[EKF_ITH + i] - dt * s3;
            }
        }
        for (int c = EKF_IBG; c < EKF_NX; c++) {
            o[c] = x[c];
        }
    }
    for (int a = 0; a < EKF_NX; a++) {
        P[a][a] += e->qdiag[a];
    }
    for (int a = 0; a < EKF_NX; a++) {
        for (int c = a + 1; c < EKF_NX; c++) {
            P[c][a] = P[a][c];
        }
    }
}

/* Inverse of a 1x1 or 3x3 matrix (cofactors, as reference/ekf.py inv_small). */
static void inv_small(int m, const float S[3][3], float O[3][3])
{
    if (m == 1) {
        O[0][0] = 1.0f / S[0][0];
        return;
    }
    float a = S[0][0], b = S[0][1], c = S[0][2];
    float d = S[1][0], e = S[1][1], f = S[1][2];
    float g = S[2][0], h = S[2][1], i = S[2][2];
    float A = e * i - f * h, B = -(d * i - f * g), C = d * h - e * g;
    float det = a * A + b * B + c * C;
    O[0][0] = A / det;
    O[1][0] = B / det;
    O[2][0] = C / det;
    O[0][1] = -(b * i - c * h) / det;
    O[1][1] = (a * i - c * g) / det;
    O[2][1] = -(a * h - b * g) / det;
    O[0][2] = (b * f - c * e) / det;
    O[1][2] = -(a * f - c * d) / det;
    O[2][2] = (a * e - b * d) / det;
}

#if defined(__GNUC__)
#define EKF_INLINE static inline __attribute__((always_inline))
#else
#define EKF_INLINE static inline
#endif

/* The update with m known at compile time at both call sites (1 and 3): the small loops unroll. */
EKF_INLINE float update_impl(ekf_t *e, int i0, const int m, float rvar, const float *y, ekf_nominal_t *nom,
                             int lock_mode, const float r[9])
{
    float (*P)[EKF_NX] = e->P;
    float S[3][3], Si[3][3], K[EKF_NX][3];
    for (int a = 0; a < m; a++) {
        for (int b = 0; b < m; b++) {
            S[a][b] = P[i0 + a][i0 + b] + (a == b ? rvar : 0.0f);
        }
    }
    inv_small(m, S, Si);
    for (int row = 0; row < EKF_NX; row++) {
        for (int b = 0; b < m; b++) {
            float s = 0.0f;
            for (int a = 0; a < m; a++) {
                s += P[row][i0 + a] * Si[a][b];
            }
            K[row][b] = s;
        }
    }
    if (lock_mode) {
        float u0 = r[6], u1 = r[7], u2 = r[8]; /* u = R^T e_z: body direction of nav up */
        for (int a = 0; a < m; a++) {
            if (lock_mode & EKF_LOCK_YAW) {
                K[EKF_ITH + 2][a] = 0.0f;
                float d = u0 * K[EKF_IBG][a] + u1 * K[EKF_IBG + 1][a] + u2 * K[EKF_IBG + 2][a];
                K[EKF_IBG][a] -= d * u0;
                K[EKF_IBG + 1][a] -= d * u1;
                K[EKF_IBG + 2][a] -= d * u2;
            }
            if (lock_mode & EKF_LOCK_BG) {
                K[EKF_IBG][a] = K[EKF_IBG + 1][a] = K[EKF_IBG + 2][a] = 0.0f;
            }
        }
    }
    float nis = 0.0f;
    for (int a = 0; a < m; a++) {
        for (int b = 0; b < m; b++) {
            nis += y[a] * Si[a][b] * y[b];
        }
    }
    float dx[EKF_NX];
    for (int row = 0; row < EKF_NX; row++) {
        float s = 0.0f;
        for (int a = 0; a < m; a++) {
            s += K[row][a] * y[a];
        }
        dx[row] = s;
    }
    /* Joseph form, H = selection of states i0..i0+m-1: AP = P - K (H P); P = AP + (rvar K - AP H^T) K^T.
     * The result is symmetric: only its upper triangle is computed (row by row, in place), then mirrored.
     * H P = rows i0.. of P, copied first because the in-place rows overwrite them. */
    float PH[3][EKF_NX];
    for (int a = 0; a < m; a++) {
        for (int c = 0; c < EKF_NX; c++) {
            PH[a][c] = P[i0 + a][c];
        }
    }
    for (int row = 0; row < EKF_NX; row++) {
        const float *k = K[row];
        float G[3]; /* rvar K - AP H^T of this row (P[row][i0+a] not yet overwritten: read before the row) */
        for (int a = 0; a < m; a++) {
            float s = 0.0f;
            for (int b = 0; b < m; b++) {
                s += k[b] * PH[b][i0 + a];
            }
            G[a] = rvar * k[a] - (P[row][i0 + a] - s);
        }
        for (int c = row; c < EKF_NX; c++) {
            float s = 0.0f, s2 = 0.0f;
            for (int a = 0; a < m; a++) {
                s += k[a] * PH[a][c];
            }
            for (int a = 0; a < m; a++) {
                s2 += G[a] * K[c][a];
            }
            P[row][c] = (P[row][c] - s) + s2;
        }
    }
    for (int row = 0; row < EKF_NX; row++) {
        for (int c = row + 1; c < EKF_NX; c++) {
            P[c][row] = P[row][c];
        }
    }
    /* Injection and reset (SPEC 7.4) */
    ins_state_t *ins = nom->ins;
    for (int i = 0; i < 3; i++) {
        ksum_add(&ins->p[i], dx[EKF_IP + i]);
        ins->v[i] += dx[EKF_IV + i];
        nom->bg[i] += dx[EKF_IBG + i];
        nom->ba[i] += dx[EKF_IBA + i];
    }
    float dq[4];
    q_exp(dq, &dx[EKF_ITH]);
    q_mul(ins->q, dq, ins->q);
    q_normalize(ins->q);
    return nis;
}

float ekf_update_block(ekf_t *e, int i0, int m, float rvar, const float *y, ekf_nominal_t *nom, int lock_mode,
                       const float r[9])
{
    if (m == 3) {
        return update_impl(e, i0, 3, rvar, y, nom, lock_mode, r);
    }
    return update_impl(e, i0, 1, rvar, y, nom, lock_mode, r);
}
