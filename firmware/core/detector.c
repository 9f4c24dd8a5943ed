/* detector.c - GLRT/ARE/MV/MAG stance detectors (reference/SPEC.md 6; mirrors reference/detectors.py). */
#include "detector.h"

#include "pn_math.h"

void det_reset(det_state_t *d)
{
    for (unsigned j = 0; j < DET_MAX_WINDOW; j++) {
        for (int i = 0; i < 3; i++) {
            d->ring_f[j][i] = d->ring_w[j][i] = 0.0f;
        }
    }
    d->n_pushed = 0;
    d->head = 0;
}

float det_step(det_state_t *d, const det_cfg_t *c, const float f_hat[3], const float w_hat[3])
{
    unsigned W = c->window;
    if (W < 1u) {
        W = 1u;
    }
    if (W > DET_MAX_WINDOW) {
        W = DET_MAX_WINDOW;
    }
    unsigned h = d->head;
    for (int i = 0; i < 3; i++) {
        d->ring_f[h][i] = f_hat[i];
        d->ring_w[h][i] = w_hat[i];
    }
    d->head = (uint8_t)((h + 1u) % W);
    if (d->n_pushed < 0xFFFFFFFFu) {
        d->n_pushed++;
    }
    if (d->n_pushed < W) {
        return NAN;
    }
    float fm[3] = {0.0f, 0.0f, 0.0f};
    for (unsigned j = 0; j < W; j++) {
        for (int i = 0; i < 3; i++) {
            fm[i] += d->ring_f[j][i];
        }
    }
    for (int i = 0; i < 3; i++) {
        fm[i] /= (float)W;
    }
    float ia = 1.0f / (c->sigma_a * c->sigma_a);
    float iw = 1.0f / (c->sigma_w * c->sigma_w);
    float T = 0.0f;
    switch (c->type) {
    case DET_GLRT: {
        float n = v3_norm(fm);
        float u[3] = {c->g * fm[0] / n, c->g * fm[1] / n, c->g * fm[2] / n};
        for (unsigned j = 0; j < W; j++) {
            float dd[3];
            v3_sub(dd, d->ring_f[j], u);
            T += v3_dot(dd, dd) * ia;
            T += v3_dot(d->ring_w[j], d->ring_w[j]) * iw;
        }
        break;
    }
    case DET_ARE:
        for (unsigned j = 0; j < W; j++) {
            T += v3_dot(d->ring_w[j], d->ring_w[j]) * iw;
        }
        break;
    case DET_MV:
        for (unsigned j = 0; j < W; j++) {
            float dd[3];
            v3_sub(dd, d->ring_f[j], fm);
            T += v3_dot(dd, dd) * ia;
        }
        break;
    default: /* DET_MAG */
        for (unsigned j = 0; j < W; j++) {
            float dm = v3_norm(d->ring_f[j]) - c->g;
            T += dm * dm * ia;
        }
        break;
    }
    return T / (float)W;
}

int det_decide(const det_cfg_t *c, float T)
{
    if (!pn_isfinite(T)) {
        return 1; /* window not full yet: stance (SPEC 6) */
    }
    return T < c->gamma;
}
