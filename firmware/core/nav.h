/* nav.h - one sample through the whole navigation (reference/SPEC.md section 8; mirrors reference/pipeline.py
 * _kernel): fusion + FDI per channel, alignment, INS, detector, EKF predict, ZUPT / ARU / magnetometer updates. */
#ifndef PYRANAV_NAV_H
#define PYRANAV_NAV_H

#include "detector.h"
#include "ekf.h"
#include "fdi.h"
#include "params_gen.h"
#include "timing.h"

/* per-sample status bits (same values as reference.pipeline ST_*) */
#define NAV_ST_STANCE       1u
#define NAV_ST_ALIGNING     2u
#define NAV_ST_ZUPT         4u
#define NAV_ST_MAG_USED     8u
#define NAV_ST_MAG_REJECTED 16u
#define NAV_ST_GAP        32u /* the interval before this sample was a gap (SPEC 8.1): nothing integrated through it */
#define NAV_ST_RELEVEL    64u /* ... and the foot moved across it: roll/pitch re-opened, the next stance re-levels */
#define NAV_GAP_SIGMA_ATT 0.5f /* rad: roll/pitch sigma after a gap in motion (SPEC 8.1; reference GAP_SIGMA_ATT) */

#define NAV_CH_GYRO 0
#define NAV_CH_ACC  1
#define NAV_CH_MAG  2

typedef struct {
    uint64_t t_us; /* sample time (unwrapped), drives dt */
    float z[3][FU_MAX_ROWS]; /* rows per channel (gyro, acc, mag) in the row order of the design; NaN invalid */
    uint8_t st[PN_MAX_SENSORS]; /* per design sensor: the sample's stream status (PROTO_SENSOR_STATUS_*) */
    uint8_t mst[PN_MAX_SENSORS]; /* ... of the held magnetometer sample, 0 when none is valid (SPEC 3 status) */
} nav_input_t;

#define NAV_FB_STATUS 16u /* fault bit 16 + i: sensor i's stream status says missing or suspect (SPEC 3) */

typedef struct {
    float p[3], v[3], q[4], bg[3], ba[3];
    float P_diag[EKF_NX];
    float w[3], f[3];
    float fdi_T[3];
    float det_T;
    float det_gamma; /* threshold in force (NaN while aligning) */
    uint32_t fault; /* SPEC 3: bit 4c+i sensor i excluded/isolated on channel c, bit 12+c detected, bit 16+i status */
    uint8_t status; /* NAV_ST_* */
    uint8_t stance;
} nav_output_t;

/* What nav_init derives from the parameters, the design and the rate; constant during a run. */
typedef struct {
    fu_design_t design;
    float sig2[3][FU_MAX_ROWS];
    fdi_cfg_t fdi_cfg[3];
    det_cfg_t det_cfg;
    ekf_cfg_t ekf_cfg;
    float rate, dt_nom, g;
    uint32_t na, na_max;
    uint8_t use_bg, use_ba, init_bg, init_mag, lever, lock_mode, aru, mag_on, use_off;
    uint8_t ins_order;
    float sigma_zupt, sigma_aru, sigma_mag, mag_norm_param, mag_rn, mag_rd, mag_gate;
    uint32_t mag_delay;
    float det_adapt, det_gamma_max, aru_min_samples;
    float gap_dt; /* a sample interval longer than this (s) is a gap: gap_max_periods / rate */
    timing_cfg_t timing; /* SPEC 2.1 alignment of the rows before fusion */
} nav_cfg_t;

/* Everything one sample hands to the next (reference.pipeline.KernelState); reset by nav_init. */
typedef struct {
    fdi_state_t fdi[3];
    det_state_t det;
    ekf_t ekf;
    ins_state_t ins;
    float bg[3], ba[3];
    float w_prev[3];
    float what_prev[3]; /* previous INS step's bias-corrected rate (ins_order 1) */
    pn_ksum_t sf[3], sw[3], sm[3];
    pn_ksum_t szg[FU_MAX_ROWS], sza[FU_MAX_ROWS]; /* still-start row sums (SPEC 4 row offsets) */
    float off_g[FU_MAX_ROWS], off_a[FU_MAX_ROWS], off_m[FU_MAX_ROWS];
    pn_ksum_t szm[FU_MAX_ROWS]; /* magnetometer row sums and counts over the alignment */
    uint32_t snm[FU_MAX_ROWS];
    uint32_t nf, nm;
    float mag_ref_norm, mag_ref_dip;
    uint32_t stance_run;
    uint8_t mag_done;
    uint8_t aligning;
    uint8_t just_aligned; /* the sample that ended the alignment was pushed into the detector already */
    float Ta_end; /* the last alignment sample's detector statistic */
    uint8_t in_low; /* adaptive detector: inside a low-statistic region */
    float run_min, prev_min;
    uint32_t n_align; /* sample index where the alignment ended */
    uint32_t n_gaps; /* gaps seen (SPEC 8.1) */
    uint64_t k;
    uint64_t t_prev_us;
    timing_state_t timing; /* SPEC 2.1 row history */
} nav_state_t;

typedef struct {
    nav_cfg_t cfg; /* configuration (from nav_init) */
    nav_state_t st; /* state */
} nav_t;

/* Profiling marks for the instruction-budget image (firmware/ports/stm32/budget): PN_NAV_MARK(block) after each
 * block of nav_step; a no-op unless the build defines it. */
#ifndef PN_NAV_MARK
#define PN_NAV_MARK(block) ((void)0)
#endif
#define NAV_MARK_START    0
#define NAV_MARK_FUSION   1
#define NAV_MARK_INS      2
#define NAV_MARK_DETECTOR 3
#define NAV_MARK_PREDICT  4
#define NAV_MARK_UPDATE   5
#define NAV_MARK_END      6

/* Configure from the parameters, a built design (geometry + mode) and per-sensor sigmas (sig[c][sensor]), at the
 * nominal sample rate (Hz). Resets all state (a new run). */
void nav_init(nav_t *n, const params_t *p, const fu_design_t *d, const float sig[3][PN_MAX_SENSORS], float rate);
void nav_cfg_init(nav_cfg_t *c, const params_t *p, const fu_design_t *d, const float sig[3][PN_MAX_SENSORS],
                  float rate);
void nav_state_reset(nav_state_t *s, const nav_cfg_t *c);
/* One sample (SPEC 8): the sub-blocks below in the order of SPEC 8.2. */
void nav_step(nav_t *n, const nav_input_t *in, nav_output_t *out);

/* The sub-blocks of nav_step (SPEC 8.2; reference/pipeline.py has each under the same name with the prefix _ in
 * place of nav_), exposed for their golden tests. Each reads the configuration and updates the state in place. */
int nav_gap_test(nav_t *n, const nav_input_t *in, float *dt);
uint32_t nav_fuse(nav_t *n, const nav_input_t *in, float dt, float w[3], float f[3], float m[3], float fdi_T[3]);
uint8_t nav_align_step(nav_t *n, const nav_input_t *in, const float w[3], const float f[3], const float m[3]);
void nav_align_accumulate(nav_t *n, const nav_input_t *in, const float w[3], const float f[3], const float m[3]);
void nav_align_finish(nav_t *n);
int nav_gap_hold(nav_t *n, float dt);
void nav_propagate(nav_t *n, const float w[3], const float f[3], float dt, float what[3], float fhat[3]);
float nav_detect(nav_t *n, const float what[3], const float fhat[3]);
float nav_detector_threshold(nav_t *n, float T);
void nav_predict(nav_t *n, float dt, float R[9]);
uint8_t nav_aiding(nav_t *n, int stance, const float w[3], const float m[3], const float R[9]);
void nav_zupt_update(nav_t *n);
void nav_aru_update(nav_t *n, const float w[3], const float R[9]);
uint8_t nav_mag_update(nav_t *n, const float m[3]);
uint8_t nav_navigate(nav_t *n, const float w[3], const float f[3], const float m[3], float dt, int gap,
                     int still_before, nav_output_t *out);
void nav_gap_release_tilt(ekf_t *e);
void nav_output(const nav_t *n, uint8_t status, int gap, const float w[3], const float f[3], nav_output_t *out);

#endif
