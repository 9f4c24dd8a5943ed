/* shim.c - a flat C API over the core's navigation blocks for Python (ctypes): the golden fixture generator and
 * the whole-pipeline comparison feed the C pipeline the same measurement rows as reference/pipeline.py.
 * Built as build/core-tests/libpnshim.so (host only; never linked into firmware). */
#include <stdint.h>
#include <string.h>

#include "detector.h"
#include "ekf.h"
#include "fdi.h"
#include "ins.h"
#include "nav.h"
#include "params_gen.h"

typedef struct {
    params_t params;
    nav_t nav;
} shim_t;

size_t shim_size(void);
void shim_defaults(void *s);
int shim_param(void *s, uint16_t id, uint32_t bits);
void shim_start(void *s, int n_sensors, int mode, float rate, const float *C, const float *r, const float *sig);
void shim_step(void *s, uint64_t t_us, const float *zg, const float *za, const float *zm, float *out);
void shim_step_status(void *s, uint64_t t_us, const float *zg, const float *za, const float *zm, const uint8_t *st,
                      const uint8_t *mst, float *out);
uint32_t shim_n_align(const void *s);

size_t shim_size(void) { return sizeof(shim_t); }

void shim_defaults(void *s)
{
    memset(s, 0, sizeof(shim_t));
    params_defaults(&((shim_t *)s)->params);
}

int shim_param(void *s, uint16_t id, uint32_t bits) { return params_set(&((shim_t *)s)->params, id, bits); }

/* C: n x 9 (row-major sensor->body), r: n x 3, sig: 3 x 4 (gyro, acc, mag sigmas per sensor) */
void shim_start(void *s, int n_sensors, int mode, float rate, const float *C, const float *r, const float *sig)
{
    shim_t *sh = s;
    float Cm[PN_MAX_SENSORS][9], rm[PN_MAX_SENSORS][3], sg[3][PN_MAX_SENSORS];
    for (int i = 0; i < n_sensors; i++) {
        for (int k = 0; k < 9; k++) Cm[i][k] = C[9 * i + k];
        for (int k = 0; k < 3; k++) rm[i][k] = r[3 * i + k];
    }
    for (int c = 0; c < 3; c++)
        for (int i = 0; i < (int)PN_MAX_SENSORS; i++) sg[c][i] = sig[4 * c + i];
    fu_design_t d;
    fu_design_build(&d, n_sensors, mode, (const float(*)[9])Cm, (const float(*)[3])rm);
    nav_init(&sh->nav, &sh->params, &d, (const float(*)[PN_MAX_SENSORS])sg, rate);
}

/* out: p3 v3 q4 bg3 ba3 P15 w3 f3 T3 detT fault status stance = 44 floats */
void shim_step(void *s, uint64_t t_us, const float *zg, const float *za, const float *zm, float *out)
{
    static const uint8_t none[PN_MAX_SENSORS] = {0};
    shim_step_status(s, t_us, zg, za, zm, none, none, out);
}

/* st, mst: the sample's per-sensor stream status and its held magnetometer sample's (PN_MAX_SENSORS each) */
void shim_step_status(void *s, uint64_t t_us, const float *zg, const float *za, const float *zm, const uint8_t *st,
                      const uint8_t *mst, float *out)
{
    shim_t *sh = s;
    nav_input_t in;
    in.t_us = t_us;
    for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
        in.st[i] = st[i];
        in.mst[i] = mst[i];
    }
    for (unsigned j = 0; j < sh->nav.cfg.design.m; j++) {
        in.z[NAV_CH_GYRO][j] = zg[j];
        in.z[NAV_CH_ACC][j] = za[j];
        in.z[NAV_CH_MAG][j] = zm[j];
    }
    nav_output_t o;
    nav_step(&sh->nav, &in, &o);
    float *p = out;
    for (int i = 0; i < 3; i++) *p++ = o.p[i];
    for (int i = 0; i < 3; i++) *p++ = o.v[i];
    for (int i = 0; i < 4; i++) *p++ = o.q[i];
    for (int i = 0; i < 3; i++) *p++ = o.bg[i];
    for (int i = 0; i < 3; i++) *p++ = o.ba[i];
    for (int i = 0; i < EKF_NX; i++) *p++ = o.P_diag[i];
    for (int i = 0; i < 3; i++) *p++ = o.w[i];
    for (int i = 0; i < 3; i++) *p++ = o.f[i];
    for (int i = 0; i < 3; i++) *p++ = o.fdi_T[i];
    *p++ = o.det_T;
    *p++ = (float)o.fault;
    *p++ = (float)o.status;
    *p++ = (float)o.stance;
}

uint32_t shim_n_align(const void *s) { return ((const shim_t *)s)->nav.st.n_align; }
