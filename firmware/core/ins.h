/* ins.h - initial alignment and strapdown step (reference/SPEC.md sections 4, 5), float32. */
#ifndef PYRANAV_INS_H
#define PYRANAV_INS_H

#include "pn_math.h"

typedef struct {
    float q[4];       /* q_nb */
    float v[3];       /* m/s, nav (ENU) */
    pn_ksum_t p[3];   /* m, nav; compensated sums: 200k float32 increments would otherwise drift by rounding */
    float f_n[3];     /* specific force in nav of the last step (used by the EKF predict) */
} ins_state_t;

/* Still-start alignment from the window means (SPEC 4). use_mag: heading from m_bar (if finite).
 * Writes q0 and the gyro bias (w_bar if est_gyro_bias else 0); *mag_norm / *mag_dip = field reference
 * (NaN if m_bar is not finite). */
void ins_align(ins_state_t *s, const float f_bar[3], const float w_bar[3], const float m_bar[3], int use_mag,
               int est_gyro_bias, float bg_out[3], float *mag_norm, float *mag_dip);

/* Strapdown step (SPEC 5) with bias-corrected w_hat, f_hat. order 0: rotation vector w_hat dt; order 1: the
 * rates are samples of a linearly varying rate: phi = (w_prev + w_hat)/2 dt + (w_prev dt) x (w_hat dt) / 12
 * (trapezoid + coning term); w_prev = the previous step's w_hat (NULL or NaN: order 0 for this step). */
void ins_step(ins_state_t *s, const float w_hat[3], const float f_hat[3], float dt, float g, const float *w_prev,
              int order);

/* Yaw of a body-frame field m leveled with roll/pitch (nav y = magnetic north). */
float ins_level_heading(const float m[3], float roll, float pitch);
/* (roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll) */
void ins_euler(const float q[4], float *roll, float *pitch, float *yaw);

static inline void ins_pos(const ins_state_t *s, float p[3])
{
    for (int i = 0; i < 3; i++) {
        p[i] = ksum_value(&s->p[i]);
    }
}

#endif
