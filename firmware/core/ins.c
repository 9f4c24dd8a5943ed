/* ins.c - alignment and strapdown mechanisation (reference/SPEC.md 4, 5; mirrors reference/ins.py). */
#include "ins.h"

float ins_level_heading(const float m[3], float roll, float pitch)
{
    float cr = pn_cosf(roll), sr = pn_sinf(roll);
    float cp = pn_cosf(pitch), sp = pn_sinf(pitch);
    float y1 = cr * m[1] - sr * m[2];
    float z1 = sr * m[1] + cr * m[2];
    float mlx = cp * m[0] + sp * z1;
    return pn_atan2f(mlx, y1);
}

void ins_euler(const float q[4], float *roll, float *pitch, float *yaw)
{
    float r[9];
    q_to_r(r, q);
    float s = r[6] > 1.0f ? 1.0f : (r[6] < -1.0f ? -1.0f : r[6]);
    *roll = pn_atan2f(r[7], r[8]);
    *pitch = -pn_asinf(s);
    *yaw = pn_atan2f(r[3], r[0]);
}

void ins_align(ins_state_t *s, const float f_bar[3], const float w_bar[3], const float m_bar[3], int use_mag,
               int est_gyro_bias, float bg_out[3], float *mag_norm, float *mag_dip)
{
    float roll = pn_atan2f(f_bar[1], f_bar[2]);
    float pitch = pn_atan2f(-f_bar[0], sqrtf(f_bar[1] * f_bar[1] + f_bar[2] * f_bar[2]));
    int mag_fin = pn_isfinite(m_bar[0]) && pn_isfinite(m_bar[1]) && pn_isfinite(m_bar[2]);
    float yaw = (use_mag && mag_fin) ? ins_level_heading(m_bar, roll, pitch) : 0.0f;
    q_from_euler(s->q, roll, pitch, yaw);
    for (int i = 0; i < 3; i++) {
        bg_out[i] = est_gyro_bias ? w_bar[i] : 0.0f;
        s->v[i] = 0.0f;
        ksum_set(&s->p[i], 0.0f);
        s->f_n[i] = 0.0f;
    }
    if (!mag_fin) {
        *mag_norm = NAN;
        *mag_dip = NAN;
        return;
    }
    float r[9], mn[3];
    q_to_r(r, s->q);
    m3_mul_v(mn, r, m_bar);
    *mag_norm = v3_norm(mn);
    *mag_dip = pn_atan2f(-mn[2], sqrtf(mn[0] * mn[0] + mn[1] * mn[1]));
}

void ins_step(ins_state_t *s, const float w_hat[3], const float f_hat[3], float dt, float g, const float *w_prev,
              int order)
{
    float phi[3], dq[4], r[9];
    if (order == 1 && w_prev && pn_isfinite(w_prev[0])) {
        float a[3], b[3];
        v3_scale(a, w_prev, dt);
        v3_scale(b, w_hat, dt);
        phi[0] = 0.5f * (a[0] + b[0]) + (a[1] * b[2] - a[2] * b[1]) / 12.0f;
        phi[1] = 0.5f * (a[1] + b[1]) + (a[2] * b[0] - a[0] * b[2]) / 12.0f;
        phi[2] = 0.5f * (a[2] + b[2]) + (a[0] * b[1] - a[1] * b[0]) / 12.0f;
    } else {
        v3_scale(phi, w_hat, dt);
    }
    q_exp(dq, phi);
    q_mul(s->q, s->q, dq);
    q_normalize(s->q);
    q_to_r(r, s->q);
    m3_mul_v(s->f_n, r, f_hat);
    for (int i = 0; i < 3; i++) {
        float a = s->f_n[i] - (i == 2 ? g : 0.0f);
        float vn = s->v[i] + a * dt;
        ksum_add(&s->p[i], 0.5f * (s->v[i] + vn) * dt);
        s->v[i] = vn;
    }
}
