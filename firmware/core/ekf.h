/* ekf.h - 15-state error-state EKF [dp dv dth dbg dba] (reference/SPEC.md section 7), float32.
 * Disabled bias blocks have zero P0 and Q, so they stay zero (identical to a 9-state filter). */
#ifndef PYRANAV_EKF_H
#define PYRANAV_EKF_H

#include "ins.h"

#define EKF_NX  15
#define EKF_IP  0
#define EKF_IV  3
#define EKF_ITH 6
#define EKF_IBG 9
#define EKF_IBA 12

typedef struct {
    float P[EKF_NX][EKF_NX];
    float qdiag[EKF_NX];  /* per-step process noise (diagonal) */
} ekf_t;

typedef struct {
    float p0_pos, p0_vel, p0_att, p0_yaw, p0_bg, p0_ba;
    float acc_psd, gyro_psd, bg_rw, ba_rw;
    uint8_t use_bg, use_ba;
} ekf_cfg_t;

/* Nominal states the EKF corrects: INS state plus bias estimates. */
typedef struct {
    ins_state_t *ins;
    float *bg;
    float *ba;
} ekf_nominal_t;

void ekf_init(ekf_t *e, const ekf_cfg_t *c, float dt);
/* P = F P F^T + Q, F = I + A dt; r = R(q) and f_n of the INS step just done. */
void ekf_predict(ekf_t *e, const float r[9], const float f_n[3], float dt);
/* Update observing states i0..i0+m-1 (m = 1 or 3) with residual y and R = rvar I; Joseph form; inject into nom.
 * lock_mode (SPEC 7.1 gain constraints, r = R(q)): bit0 EKF_LOCK_YAW zeroes the dth_z gain and the yaw-rate
 * component of the dbg gain; bit1 EKF_LOCK_BG zeroes the whole dbg gain.
 * Returns the normalised innovation squared y^T S^-1 y. */
#define EKF_LOCK_YAW 1
#define EKF_LOCK_BG  2
float ekf_update_block(ekf_t *e, int i0, int m, float rvar, const float *y, ekf_nominal_t *nom, int lock_mode,
                       const float r[9]);
/* Innovation variance S = P[i0][i0] + rvar of a scalar update (for gating before the update). */
static inline float ekf_scalar_s(const ekf_t *e, int i0, float rvar) { return e->P[i0][i0] + rvar; }

#endif
