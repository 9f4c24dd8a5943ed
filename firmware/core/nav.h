/* nav.h - one sample through the whole navigation (reference/SPEC.md section 8; mirrors reference/pipeline.py
 * _kernel): fusion + FDI per channel, alignment, INS, detector, EKF predict, ZUPT / ARU / magnetometer updates. */
#ifndef PYRANAV_NAV_H
#define PYRANAV_NAV_H

#include "detector.h"
#include "ekf.h"
#include "fdi.h"
#include "params_gen.h"

/* per-sample status bits (same values as reference.pipeline ST_*) */
#define NAV_ST_STANCE 1u
#define NAV_ST_ALIGNING 2u
#define NAV_ST_ZUPT 4u
#define NAV_ST_MAG_USED 8u
#define NAV_ST_MAG_REJECTED 16u
#define NAV_ST_GAP 32u     /* the interval before this sample was a gap (SPEC 8.1): nothing integrated through it */
#define NAV_ST_RELEVEL 64u /* ... and the foot moved across it: roll/pitch re-opened, the next stance re-levels */
#define NAV_GAP_SIGMA_ATT 0.5f /* rad: roll/pitch sigma after a gap in motion (SPEC 8.1; reference GAP_SIGMA_ATT) */

#define NAV_CH_GYRO 0
#define NAV_CH_ACC 1
#define NAV_CH_MAG 2

typedef struct {
    uint64_t t_us;                 /* sample time (unwrapped), drives dt */
    float z[3][FU_MAX_ROWS];       /* rows per channel (gyro, acc, mag) in the row order of the design; NaN invalid */
} nav_input_t;

typedef struct {
    float p[3], v[3], q[4], bg[3], ba[3];
    float P_diag[EKF_NX];
    float w[3], f[3];
    float fdi_T[3];
    float det_T;
    float det_gamma;  /* threshold in force (NaN while aligning) */
    uint16_t fault;   /* SPEC 3: bit 4c+i sensor i excluded/isolated on channel c, bit 12+c detected */
    uint8_t status;   /* NAV_ST_* */
    uint8_t stance;
} nav_output_t;

typedef struct {
    /* configuration (copied at nav_init) */
    fu_design_t design;
    float sig2[3][FU_MAX_ROWS];
    fdi_cfg_t fdi_cfg[3];
    det_cfg_t det_cfg;
    ekf_cfg_t ekf_cfg;
    float rate, dt_nom, g;
    uint32_t na, na_max;
    uint8_t use_bg, use_ba, init_bg, init_mag, lever, lock_mode, aru, mag_on, use_off;
    float sigma_zupt, sigma_aru, sigma_mag, mag_norm_param, mag_rn, mag_rd, mag_gate;
    uint32_t mag_delay;
    float det_adapt, det_gamma_max, aru_min_samples;
    float gap_dt; /* a sample interval longer than this (s) is a gap: gap_max_periods / rate */
    /* state */
    fdi_state_t fdi[3];
    det_state_t det;
    ekf_t ekf;
    ins_state_t ins;
    float bg[3], ba[3];
    float w_prev[3];
    float what_prev[3];   /* previous INS step's bias-corrected rate (ins_order 1) */
    uint8_t ins_order;
    pn_ksum_t sf[3], sw[3], sm[3];
    pn_ksum_t szg[FU_MAX_ROWS], sza[FU_MAX_ROWS];   /* still-start row sums (SPEC 4 row offsets) */
    float off_g[FU_MAX_ROWS], off_a[FU_MAX_ROWS], off_m[FU_MAX_ROWS];
    pn_ksum_t szm[FU_MAX_ROWS];   /* magnetometer row sums and counts over the alignment */
    uint32_t snm[FU_MAX_ROWS];
    uint32_t nf, nm;
    float mag_ref_norm, mag_ref_dip;
    uint32_t stance_run;
    uint8_t mag_done;
    uint8_t aligning;
    uint8_t just_aligned; /* the sample that ended the alignment was pushed into the detector already */
    float Ta_end;         /* its detector statistic */
    uint8_t in_low;       /* adaptive detector: inside a low-statistic region */
    float run_min, prev_min;
    uint32_t n_align;   /* sample index where the alignment ended */
    uint32_t n_gaps;    /* gaps seen (SPEC 8.1) */
    uint64_t k;
    uint64_t t_prev_us;
} nav_t;

/* Profiling marks for the instruction-budget image (firmware/ports/stm32/budget): PN_NAV_MARK(block) after each
 * block of nav_step; a no-op unless the build defines it. */
#ifndef PN_NAV_MARK
#define PN_NAV_MARK(block) ((void)0)
#endif
#define NAV_MARK_START 0
#define NAV_MARK_FUSION 1
#define NAV_MARK_INS 2
#define NAV_MARK_DETECTOR 3
#define NAV_MARK_PREDICT 4
#define NAV_MARK_UPDATE 5
#define NAV_MARK_END 6

/* Configure from the parameters, a built design (geometry + mode) and per-sensor sigmas (sig[c][sensor]), at the
 * nominal sample rate (Hz). Resets all state (a new run). */
void nav_init(nav_t *n, const params_t *p, const fu_design_t *d, const float sig[3][PN_MAX_SENSORS], float rate);
void nav_step(nav_t *n, const nav_input_t *in, nav_output_t *out);

#endif
