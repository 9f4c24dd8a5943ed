/* nav.c - the per-sample pipeline (reference/SPEC.md 8). nav_step runs the sub-blocks of SPEC 8.2, each the same
 * block under the same name as in reference/pipeline.py (nav_X here is _X there); golden fixtures per sub-block
 * (firmware/tests/test_nav.c) and the whole-pipeline fixtures keep the two equal. */
#include "nav.h"

#include "pn_math.h"
#include "proto_gen.h"

/* ---------------------------------------------------------------------------------------------- configuration */

/* fusion and FDI per channel: row variances from the per-sensor sigmas (SPEC 2, 3) */
static void cfg_fusion(nav_cfg_t *c, const params_t *p, const fu_design_t *d, const float sig[3][PN_MAX_SENSORS])
{
    c->design = *d;
    for (int ch = 0; ch < 3; ch++) {
        for (unsigned j = 0; j < d->m; j++) {
            float s = sig[ch][d->sensor[j]];
            c->sig2[ch][j] = s * s;
        }
    }
    const float rel[3] = {p->fdi_rel_gyro, p->fdi_rel_acc, p->fdi_rel_mag};
    for (int ch = 0; ch < 3; ch++) {
        c->fdi_cfg[ch].enable = (uint8_t)(p->fdi_enable != 0u);
        c->fdi_cfg[ch].persist = (uint16_t)p->fdi_persist;
        c->fdi_cfg[ch].zq = p->fdi_threshold;
        c->fdi_cfg[ch].rel = rel[ch];
    }
    c->lever = (uint8_t)(p->lever_arm_comp != 0u);
}

/* the detector and its adaptive threshold (SPEC 6) */
static void cfg_detector(nav_cfg_t *c, const params_t *p)
{
    c->det_cfg.type = (uint8_t)p->detector_type;
    c->det_cfg.window = (uint8_t)p->detector_window;
    c->det_cfg.sigma_a = p->detector_sigma_a;
    c->det_cfg.sigma_w = p->detector_sigma_g;
    c->det_cfg.gamma = p->detector_gamma;
    c->det_cfg.g = p->gravity;
    c->det_adapt = p->detector_adapt;
    c->det_gamma_max = p->detector_gamma_max;
}

/* the EKF and its aiding (SPEC 7) */
static void cfg_ekf(nav_cfg_t *c, const params_t *p, float rate)
{
    c->use_bg = (uint8_t)((p->ekf_bias_states & 1u) != 0u);
    c->use_ba = (uint8_t)((p->ekf_bias_states & 2u) != 0u);
    ekf_cfg_t *e = &c->ekf_cfg;
    e->p0_pos = p->ekf_init_sigma_pos;
    e->p0_vel = p->ekf_init_sigma_vel;
    e->p0_att = p->ekf_init_sigma_att;
    e->p0_yaw = p->ekf_init_sigma_yaw;
    e->p0_bg = p->ekf_init_sigma_gyro_bias;
    e->p0_ba = p->ekf_init_sigma_acc_bias;
    e->acc_psd = p->ekf_sigma_acc;
    e->gyro_psd = p->ekf_sigma_gyro;
    e->bg_rw = p->ekf_sigma_gyro_bias;
    e->ba_rw = p->ekf_sigma_acc_bias;
    e->use_bg = c->use_bg;
    e->use_ba = c->use_ba;
    c->lock_mode = (uint8_t)p->ekf_zupt_yaw_lock;
    c->aru = (uint8_t)(p->ekf_aru != 0u);
    c->mag_on = (uint8_t)(p->mag_enable != 0u);
    c->sigma_zupt = p->ekf_sigma_zupt;
    c->sigma_aru = p->ekf_sigma_aru;
    c->sigma_mag = p->mag_sigma_heading;
    c->mag_norm_param = p->mag_field_norm;
    c->mag_rn = p->mag_reject_norm;
    c->mag_rd = p->mag_reject_dip;
    c->mag_gate = p->mag_gate;
    c->mag_delay = p->mag_stance_delay;
    c->aru_min_samples = p->ekf_aru_min_still_s * rate;
}

void nav_cfg_init(nav_cfg_t *c, const params_t *p, const fu_design_t *d, const float sig[3][PN_MAX_SENSORS], float rate)
{
    cfg_fusion(c, p, d, sig);
    cfg_detector(c, p);
    cfg_ekf(c, p, rate);
    c->g = p->gravity;
    c->rate = rate;
    c->dt_nom = 1.0f / rate;
    /* round half up; the reference's round() (half to even) differs only at exactly .5 */
    float na = p->init_time_s * rate + 0.5f, na_max = p->init_max_s * rate + 0.5f;
    if (!(na < 4e9f)) {
        na = 4e9f; /* absurd rates or times must not overflow the sample counts */
    }
    if (!(na_max < 4e9f)) {
        na_max = 4e9f;
    }
    c->na = na < 1.0f ? 1u : (uint32_t)na;
    c->na_max = na_max < (float)c->na ? c->na : (uint32_t)na_max;
    c->init_bg = (uint8_t)(p->init_gyro_bias != 0u);
    c->init_mag = (uint8_t)(p->init_use_mag != 0u);
    c->use_off = (uint8_t)(p->init_row_offsets != 0u);
    c->ins_order = (uint8_t)p->ins_order;
    c->gap_dt = p->gap_max_periods / rate;
    timing_cfg_init(&c->timing, p, d, rate);
}

/* the state before the first sample: aligning, q = [1,0,0,0], everything else zero (SPEC 4; pipeline.new_state) */
void nav_state_reset(nav_state_t *s, const nav_cfg_t *c)
{
    for (int ch = 0; ch < 3; ch++) {
        fdi_reset(&s->fdi[ch]);
    }
    det_reset(&s->det);
    for (unsigned j = 0; j < FU_MAX_ROWS; j++) {
        ksum_set(&s->szg[j], 0.0f);
        ksum_set(&s->sza[j], 0.0f);
        ksum_set(&s->szm[j], 0.0f);
        s->snm[j] = 0;
        s->off_g[j] = s->off_a[j] = s->off_m[j] = 0.0f;
    }
    ekf_init(&s->ekf, &c->ekf_cfg, c->dt_nom); /* the nominal step's Q; P is set at the end of the alignment */
    for (int r = 0; r < EKF_NX; r++) {
        for (int col = 0; col < EKF_NX; col++) {
            s->ekf.P[r][col] = 0.0f;
        }
    }
    s->ins.q[0] = 1.0f;
    s->ins.q[1] = s->ins.q[2] = s->ins.q[3] = 0.0f;
    for (int i = 0; i < 3; i++) {
        s->ins.v[i] = 0.0f;
        ksum_set(&s->ins.p[i], 0.0f);
        s->ins.f_n[i] = 0.0f;
        s->bg[i] = s->ba[i] = 0.0f;
        s->w_prev[i] = NAN;
        s->what_prev[i] = NAN;
        ksum_set(&s->sf[i], 0.0f);
        ksum_set(&s->sw[i], 0.0f);
        ksum_set(&s->sm[i], 0.0f);
    }
    s->nf = s->nm = 0;
    s->mag_ref_norm = s->mag_ref_dip = NAN;
    s->stance_run = 0;
    s->mag_done = 0;
    s->aligning = 1;
    s->just_aligned = 0;
    s->Ta_end = NAN;
    s->in_low = 0;
    s->run_min = INFINITY;
    s->prev_min = NAN;
    s->n_align = 0;
    s->n_gaps = 0;
    s->k = 0;
    s->t_prev_us = 0;
    timing_reset(&s->timing);
}

void nav_init(nav_t *n, const params_t *p, const fu_design_t *d, const float sig[3][PN_MAX_SENSORS], float rate)
{
    nav_cfg_init(&n->cfg, p, d, sig, rate);
    nav_state_reset(&n->st, &n->cfg);
}

/* ---------------------------------------------------------------------------------------------- sub-blocks */

/* SPEC 8 step 0, 8.1: the interval since the previous sample (*dt) and whether it is a gap; across a gap the
 * previous rate is invalid (no rate derivative). */
int nav_gap_test(nav_t *n, const nav_input_t *in, float *dt)
{
    nav_state_t *s = &n->st;
    *dt = s->k > 0 ? (float)(in->t_us - s->t_prev_us) / 1e6f : n->cfg.dt_nom;
    s->t_prev_us = in->t_us;
    int gap = s->k > 0 && *dt > n->cfg.gap_dt;
    if (gap) {
        s->n_gaps++;
        for (int i = 0; i < 3; i++) {
            s->w_prev[i] = NAN;
        }
    }
    return gap;
}

/* The sample's stream status (SPEC 3 status): drop[c] bit j = row j suspect on channel c (saturated there, or
 * stale); returns the status fault bits (16 + i: sensor i missing, bus error, saturated or stale). */
static uint32_t nav_status_rows(const fu_design_t *d, const nav_input_t *in, uint16_t drop[3])
{
    const uint8_t flag_imu = PROTO_SENSOR_STATUS_MISSING | PROTO_SENSOR_STATUS_BUS_ERROR |
                             PROTO_SENSOR_STATUS_ACCEL_SAT | PROTO_SENSOR_STATUS_GYRO_SAT | PROTO_SENSOR_STATUS_STALE;
    const uint8_t flag_mag = PROTO_SENSOR_STATUS_MAG_OVERFLOW | PROTO_SENSOR_STATUS_STALE;
    drop[0] = drop[1] = drop[2] = 0;
    for (unsigned j = 0; j < d->m; j++) {
        unsigned i = d->sensor[j];
        uint16_t b = (uint16_t)(1u << j);
        if (in->st[i] & (PROTO_SENSOR_STATUS_GYRO_SAT | PROTO_SENSOR_STATUS_STALE)) {
            drop[NAV_CH_GYRO] = (uint16_t)(drop[NAV_CH_GYRO] | b);
        }
        if (in->st[i] & (PROTO_SENSOR_STATUS_ACCEL_SAT | PROTO_SENSOR_STATUS_STALE)) {
            drop[NAV_CH_ACC] = (uint16_t)(drop[NAV_CH_ACC] | b);
        }
        if (in->mst[i] & flag_mag) {
            drop[NAV_CH_MAG] = (uint16_t)(drop[NAV_CH_MAG] | b);
        }
    }
    uint32_t bits = 0;
    for (unsigned i = 0; i < d->n_sensors; i++) {
        if ((in->st[i] & flag_imu) || (in->mst[i] & flag_mag)) {
            bits |= 1u << (NAV_FB_STATUS + i);
        }
    }
    return bits;
}

/* SPEC 8 step 1 (sections 2, 3): the sample's rows, less the still-start row offsets once aligned (SPEC 4), fused
 * per channel with FDI (none while aligning) -> w, f, m, the parity statistics into fdi_T; the rate derivative
 * and lever arm between gyro and accel. Returns the fault mask (SPEC 3). */
uint32_t nav_fuse(nav_t *n, const nav_input_t *in, float dt, float w[3], float f[3], float m[3], float fdi_T[3])
{
    const nav_cfg_t *c = &n->cfg;
    nav_state_t *s = &n->st;
    fdi_out_t og, oa, om;
    unsigned mrows = c->design.m;
    float zg[FU_MAX_ROWS], za[FU_MAX_ROWS], zm[FU_MAX_ROWS];
    int off = c->use_off && !s->aligning;
    for (unsigned j = 0; j < mrows; j++) {
        zg[j] = off ? in->z[NAV_CH_GYRO][j] - s->off_g[j] : in->z[NAV_CH_GYRO][j];
        za[j] = off ? in->z[NAV_CH_ACC][j] - s->off_a[j] : in->z[NAV_CH_ACC][j];
        zm[j] = off ? in->z[NAV_CH_MAG][j] - s->off_m[j] : in->z[NAV_CH_MAG][j];
    }
    fdi_cfg_t fc[3]; /* no isolation/exclusion while aligning (the still start defines the row offsets) */
    for (int ch = 0; ch < 3; ch++) {
        fc[ch] = c->fdi_cfg[ch];
        if (s->aligning) {
            fc[ch].enable = 0;
        }
    }
    uint16_t drop[3];
    uint32_t fault = nav_status_rows(&c->design, in, drop);
    fdi_channel_step_drop(&s->fdi[NAV_CH_GYRO], &fc[NAV_CH_GYRO], &c->design, zg, c->sig2[NAV_CH_GYRO],
                          drop[NAV_CH_GYRO], &og);
    v3_copy(w, og.x);
    float dw[3] = {0.0f, 0.0f, 0.0f};
    if (pn_isfinite(w[0]) && pn_isfinite(s->w_prev[0])) {
        for (int i = 0; i < 3; i++) {
            dw[i] = (w[i] - s->w_prev[i]) / dt;
        }
    }
    if (c->lever && pn_isfinite(w[0])) {
        fu_lever_arm(&c->design, za, w, dw);
    }
    fdi_channel_step_drop(&s->fdi[NAV_CH_ACC], &fc[NAV_CH_ACC], &c->design, za, c->sig2[NAV_CH_ACC], drop[NAV_CH_ACC],
                          &oa);
    fdi_channel_step_drop(&s->fdi[NAV_CH_MAG], &fc[NAV_CH_MAG], &c->design, zm, c->sig2[NAV_CH_MAG], drop[NAV_CH_MAG],
                          &om);
    v3_copy(f, oa.x);
    v3_copy(m, om.x);
    v3_copy(s->w_prev, w);
    const fdi_out_t *oc[3] = {&og, &oa, &om};
    for (int ch = 0; ch < 3; ch++) {
        fault |= (uint32_t)fdi_sensor_bits(&s->fdi[ch], oc[ch]) << (4 * ch);
        if (oc[ch]->detected) {
            fault |= 1u << (12 + ch);
        }
        fdi_T[ch] = oc[ch]->T;
    }
    return fault;
}

/* SPEC 4, SPEC 8 step 2: one still-start sample: pushed raw into the detector (its statistic kept in Ta_end); the
 * alignment lasts at least na samples, then until the detector sees motion (or na_max). Returns the sample's
 * status: stance + aligning while it goes on, 0 at the sample that ends it. */
uint8_t nav_align_step(nav_t *n, const nav_input_t *in, const float w[3], const float f[3], const float m[3])
{
    const nav_cfg_t *c = &n->cfg;
    nav_state_t *s = &n->st;
    float Ta = NAN;
    if (pn_isfinite(w[0]) && pn_isfinite(f[0])) {
        Ta = det_step(&s->det, &c->det_cfg, f, w);
    }
    s->Ta_end = Ta;
    int moving = pn_isfinite(Ta) && Ta >= c->det_cfg.gamma;
    if ((s->k >= c->na && moving) || s->k >= c->na_max) {
        nav_align_finish(n);
        return 0u;
    }
    nav_align_accumulate(n, in, w, f, m);
    return NAV_ST_STANCE | NAV_ST_ALIGNING;
}

/* SPEC 4: add one still-start sample to the sums of f, w (valid inertial sample), m (valid mag) and to the per-row
 * sums the row offsets come from. */
void nav_align_accumulate(nav_t *n, const nav_input_t *in, const float w[3], const float f[3], const float m[3])
{
    nav_state_t *s = &n->st;
    unsigned mrows = n->cfg.design.m;
    if (pn_isfinite(w[0]) && pn_isfinite(f[0])) {
        for (int i = 0; i < 3; i++) {
            ksum_add(&s->sf[i], f[i]);
            ksum_add(&s->sw[i], w[i]);
        }
        for (unsigned j = 0; j < mrows; j++) {
            float g = in->z[NAV_CH_GYRO][j], a = in->z[NAV_CH_ACC][j];
            ksum_add(&s->szg[j], pn_isfinite(g) ? g : 0.0f);
            ksum_add(&s->sza[j], pn_isfinite(a) ? a : 0.0f);
        }
        s->nf++;
    }
    if (pn_isfinite(m[0])) {
        for (int i = 0; i < 3; i++) {
            ksum_add(&s->sm[i], m[i]);
        }
        s->nm++;
        for (unsigned j = 0; j < mrows; j++) {
            if (pn_isfinite(in->z[NAV_CH_MAG][j])) {
                ksum_add(&s->szm[j], in->z[NAV_CH_MAG][j]);
                s->snm[j]++;
            }
        }
    }
}

/* SPEC 4: end the alignment at this sample: the row offsets, attitude, gyro bias and magnetic reference from the
 * means, and the initial covariance P0. */
void nav_align_finish(nav_t *n)
{
    const nav_cfg_t *c = &n->cfg;
    nav_state_t *s = &n->st;
    unsigned mrows = c->design.m;
    s->aligning = 0;
    s->just_aligned = 1;
    s->n_align = (uint32_t)s->k;
    float fb[3], wb[3], mb[3];
    float nf = (float)(s->nf > 0 ? s->nf : 1u);
    for (int i = 0; i < 3; i++) {
        fb[i] = ksum_value(&s->sf[i]) / nf;
        wb[i] = ksum_value(&s->sw[i]) / nf;
        mb[i] = s->nm > 0 ? ksum_value(&s->sm[i]) / (float)s->nm : NAN;
    }
    if (c->use_off && s->nf > 0) {
        /* still-start row offsets (SPEC 4): the gyro rows' mean (the rate is zero) and the accel rows' mean WLS
         * residual (gravity lies in the range of H, the biases' parity part does not) */
        for (unsigned j = 0; j < mrows; j++) {
            const float *h = c->design.h[j];
            s->off_g[j] = ksum_value(&s->szg[j]) / nf;
            s->off_a[j] = ksum_value(&s->sza[j]) / nf - (h[0] * fb[0] + h[1] * fb[1] + h[2] * fb[2]);
        }
        v3_set(wb, 0.0f, 0.0f, 0.0f);
    }
    if (c->use_off && s->nm > 0) { /* magnetometer rows: the mean residual (hard-iron differences) */
        for (unsigned j = 0; j < mrows; j++) {
            if (s->snm[j] > 0) {
                const float *h = c->design.h[j];
                s->off_m[j] = ksum_value(&s->szm[j]) / (float)s->snm[j] - (h[0] * mb[0] + h[1] * mb[1] + h[2] * mb[2]);
            }
        }
    }
    ins_align(&s->ins, fb, wb, mb, c->init_mag, c->init_bg, s->bg, &s->mag_ref_norm, &s->mag_ref_dip);
    if (c->mag_norm_param > 0.0f) {
        s->mag_ref_norm = c->mag_norm_param;
    }
    ekf_init(&s->ekf, &c->ekf_cfg, c->dt_nom);
}

/* SPEC 8.1 hold, after the alignment: the state is held across the gap (the INS step uses the nominal dt), the
 * covariance grows by the process noise of the missing interval (F = I: no mechanisation ran over it); the stance
 * run restarts. Returns whether the foot was in stance before the gap. */
int nav_gap_hold(nav_t *n, float dt)
{
    nav_state_t *s = &n->st;
    ekf_t tmp;
    ekf_init(&tmp, &n->cfg.ekf_cfg, dt - n->cfg.dt_nom);
    for (int i = 0; i < EKF_NX; i++) {
        s->ekf.P[i][i] += tmp.qdiag[i];
    }
    for (int i = 0; i < 3; i++) {
        s->what_prev[i] = NAN;
    }
    int still_before = s->stance_run > 0u;
    s->stance_run = 0;
    s->mag_done = 0;
    return still_before;
}

/* After a gap in motion (SPEC 8.1): roll and pitch are unknown; their covariance rows and columns become
 * NAV_GAP_SIGMA_ATT^2 on the diagonal and zero elsewhere; the ZUPTs of the next stance re-level them. */
void nav_gap_release_tilt(ekf_t *e)
{
    for (int i = 0; i < EKF_NX; i++) {
        e->P[EKF_ITH][i] = e->P[i][EKF_ITH] = 0.0f;
        e->P[EKF_ITH + 1][i] = e->P[i][EKF_ITH + 1] = 0.0f;
    }
    e->P[EKF_ITH][EKF_ITH] = e->P[EKF_ITH + 1][EKF_ITH + 1] = NAV_GAP_SIGMA_ATT * NAV_GAP_SIGMA_ATT;
}

/* SPEC 5, SPEC 8 step 3: the strapdown step with the bias-corrected rate and specific force (what, fhat, for the
 * detector). */
void nav_propagate(nav_t *n, const float w[3], const float f[3], float dt, float what[3], float fhat[3])
{
    nav_state_t *s = &n->st;
    v3_sub(what, w, s->bg);
    v3_sub(fhat, f, s->ba);
    ins_step(&s->ins, what, fhat, dt, n->cfg.g, s->what_prev, n->cfg.ins_order);
    v3_copy(s->what_prev, what);
}

/* SPEC 6, SPEC 8 step 4: the detector statistic of a navigating sample. The sample that ended the alignment was
 * pushed (raw) by it already: its statistic stands. */
float nav_detect(nav_t *n, const float what[3], const float fhat[3])
{
    nav_state_t *s = &n->st;
    if (s->just_aligned) {
        s->just_aligned = 0;
        return s->Ta_end;
    }
    return det_step(&s->det, &n->cfg.det_cfg, fhat, what);
}

/* SPEC 6: the threshold in force at this sample. Adaptive (det_adapt = c > 0): c x the minimum statistic of the
 * previous low region, clamped to [gamma, det_gamma_max], computed before this sample updates the region
 * tracking; else gamma. */
float nav_detector_threshold(nav_t *n, float T)
{
    const nav_cfg_t *c = &n->cfg;
    nav_state_t *s = &n->st;
    float gam = c->det_cfg.gamma;
    if (c->det_adapt > 0.0f) {
        if (pn_isfinite(s->prev_min)) {
            float a = c->det_adapt * s->prev_min;
            gam = a > c->det_cfg.gamma ? a : c->det_cfg.gamma;
            if (gam > c->det_gamma_max) {
                gam = c->det_gamma_max;
            }
        }
        if (pn_isfinite(T) && T < c->det_gamma_max) {
            s->in_low = 1;
            if (T < s->run_min) {
                s->run_min = T;
            }
        } else if (s->in_low) {
            s->in_low = 0;
            s->prev_min = s->run_min;
            s->run_min = INFINITY;
        }
    }
    return gam;
}

/* SPEC 7 predict, SPEC 8 step 5; an irregular step gets its own Q. R: R(q) of the predict (the ARU uses it). */
void nav_predict(nav_t *n, float dt, float R[9])
{
    nav_state_t *s = &n->st;
    q_to_r(R, s->ins.q);
    if (dt != n->cfg.dt_nom) { /* irregular step: this step's Q from its own dt */
        ekf_cfg_t c = n->cfg.ekf_cfg;
        ekf_t tmp;
        ekf_init(&tmp, &c, dt);
        float save[EKF_NX];
        for (int i = 0; i < EKF_NX; i++) {
            save[i] = s->ekf.qdiag[i];
            s->ekf.qdiag[i] = tmp.qdiag[i];
        }
        ekf_predict(&s->ekf, R, s->ins.f_n, dt);
        for (int i = 0; i < EKF_NX; i++) {
            s->ekf.qdiag[i] = save[i];
        }
    } else {
        ekf_predict(&s->ekf, R, s->ins.f_n, dt);
    }
}

/* SPEC 8 step 6, the aiding scheduler (the role of PX4 ECL's control.cpp): in stance the ZUPT (7.1), then the ARU
 * once the stance has lasted ekf_aru_min_still_s (7.2), then one magnetometer heading per stance after
 * mag_stance_delay samples (7.3); out of stance the stance run and the once-per-stance flag reset. Returns the
 * status bits of the updates. */
uint8_t nav_aiding(nav_t *n, int stance, const float w[3], const float m[3], const float R[9])
{
    const nav_cfg_t *c = &n->cfg;
    nav_state_t *s = &n->st;
    if (!stance) {
        s->stance_run = 0;
        s->mag_done = 0;
        return 0u;
    }
    uint8_t status = NAV_ST_STANCE | NAV_ST_ZUPT;
    s->stance_run++;
    nav_zupt_update(n);
    if (c->aru && c->use_bg && (float)s->stance_run > c->aru_min_samples) { /* ARU in long stances only */
        nav_aru_update(n, w, R);
    }
    if (c->mag_on && !s->mag_done && s->stance_run > c->mag_delay && pn_isfinite(m[0]) &&
        pn_isfinite(s->mag_ref_norm)) {
        s->mag_done = 1; /* the attempt counts: no second try in this stance */
        status = (uint8_t)(status | nav_mag_update(n, m));
    }
    return status;
}

/* SPEC 7.1: the zero-velocity update (y = -v), with the ekf_zupt_yaw_lock gain constraints. */
void nav_zupt_update(nav_t *n)
{
    nav_state_t *s = &n->st;
    ekf_nominal_t nom = {&s->ins, s->bg, s->ba};
    float y3[3], Rz[9];
    for (int i = 0; i < 3; i++) {
        y3[i] = -s->ins.v[i];
    }
    q_to_r(Rz, s->ins.q);
    ekf_update_block(&s->ekf, EKF_IV, 3, n->cfg.sigma_zupt * n->cfg.sigma_zupt, y3, &nom, n->cfg.lock_mode, Rz);
}

/* SPEC 7.2: the angular-rate update (y = w - b_g, b_g after the ZUPT), R the predict's rotation. */
void nav_aru_update(nav_t *n, const float w[3], const float R[9])
{
    nav_state_t *s = &n->st;
    ekf_nominal_t nom = {&s->ins, s->bg, s->ba};
    float y3[3];
    for (int i = 0; i < 3; i++) {
        y3[i] = w[i] - s->bg[i];
    }
    ekf_update_block(&s->ekf, EKF_IBG, 3, n->cfg.sigma_aru * n->cfg.sigma_aru, y3, &nom, 0, R);
}

static float wrap_pi(float y)
{
    while (y > PN_PI) {
        y -= 2.0f * PN_PI;
    }
    while (y <= -PN_PI) {
        y += 2.0f * PN_PI;
    }
    return y;
}

/* SPEC 7.3: one magnetometer heading update, unless the field's norm or dip or the innovation gate rejects it.
 * Returns NAV_ST_MAG_USED or NAV_ST_MAG_REJECTED. */
uint8_t nav_mag_update(nav_t *n, const float m[3])
{
    const nav_cfg_t *c = &n->cfg;
    nav_state_t *s = &n->st;
    ekf_nominal_t nom = {&s->ins, s->bg, s->ba};
    float R[9], mn[3], roll, pitch, yaw;
    q_to_r(R, s->ins.q);
    ins_euler(s->ins.q, &roll, &pitch, &yaw);
    m3_mul_v(mn, R, m);
    float nrm = v3_norm(mn);
    float dip = pn_atan2f(-mn[2], sqrtf(mn[0] * mn[0] + mn[1] * mn[1]));
    float y = wrap_pi(ins_level_heading(m, roll, pitch) - yaw);
    float rv = c->sigma_mag * c->sigma_mag;
    float S = ekf_scalar_s(&s->ekf, EKF_ITH + 2, rv);
    if (fabsf(nrm - s->mag_ref_norm) > c->mag_rn || fabsf(dip - s->mag_ref_dip) > c->mag_rd ||
        y * y / S > c->mag_gate) {
        return NAV_ST_MAG_REJECTED;
    }
    ekf_update_block(&s->ekf, EKF_ITH + 2, 1, rv, &y, &nom, 0, R);
    return NAV_ST_MAG_USED;
}

/* SPEC 8 steps 3-6 of a sample after the alignment with a valid inertial sample: propagate, detect (and the tilt
 * release after a gap in motion, 8.1), predict, aiding. Writes det_T and det_gamma; returns the status. */
uint8_t nav_navigate(nav_t *n, const float w[3], const float f[3], const float m[3], float dt, int gap,
                     int still_before, nav_output_t *out)
{
    float what[3], fhat[3], R[9];
    nav_propagate(n, w, f, dt, what, fhat);
    PN_NAV_MARK(NAV_MARK_INS);
    float T = nav_detect(n, what, fhat);
    float gam = nav_detector_threshold(n, T);
    out->det_T = T;
    out->det_gamma = gam;
    int stance = !pn_isfinite(T) || T < gam;
    uint8_t status = 0u;
    if (gap && !(still_before && stance)) { /* the foot moved across the gap: its tilt is unknown */
        nav_gap_release_tilt(&n->st.ekf);
        status |= NAV_ST_RELEVEL;
    }
    PN_NAV_MARK(NAV_MARK_DETECTOR);
    nav_predict(n, dt, R);
    PN_NAV_MARK(NAV_MARK_PREDICT);
    status = (uint8_t)(status | nav_aiding(n, stance, w, m, R));
    PN_NAV_MARK(NAV_MARK_UPDATE);
    return status;
}

/* SPEC 8 step 7: the sample's outputs. */
void nav_output(const nav_t *n, uint8_t status, int gap, const float w[3], const float f[3], nav_output_t *out)
{
    const nav_state_t *s = &n->st;
    if (gap) {
        status |= NAV_ST_GAP;
    }
    out->status = status;
    out->stance = (uint8_t)((status & NAV_ST_STANCE) != 0u);
    ins_pos(&s->ins, out->p);
    v3_copy(out->v, s->ins.v);
    for (int i = 0; i < 4; i++) {
        out->q[i] = s->ins.q[i];
    }
    v3_copy(out->bg, s->bg);
    v3_copy(out->ba, s->ba);
    v3_copy(out->w, w);
    v3_copy(out->f, f);
    for (int i = 0; i < EKF_NX; i++) {
        out->P_diag[i] = s->ekf.P[i][i];
    }
}

/* ---------------------------------------------------------------------------------------------- one sample */

void nav_step(nav_t *n, const nav_input_t *in, nav_output_t *out)
{
    nav_state_t *s = &n->st;
    float dt, w[3], f[3], m[3];
    int gap = nav_gap_test(n, in, &dt);
    nav_input_t al;
    if (n->cfg.timing.on) { /* SPEC 2.1: the fusion input at one common instant */
        al = *in;
        timing_step(&n->cfg.timing, &s->timing, in->z[NAV_CH_GYRO], in->z[NAV_CH_ACC], gap, al.z[NAV_CH_GYRO],
                    al.z[NAV_CH_ACC]);
        in = &al;
    }
    PN_NAV_MARK(NAV_MARK_START);
    out->fault = nav_fuse(n, in, dt, w, f, m, out->fdi_T);
    PN_NAV_MARK(NAV_MARK_FUSION);
    uint8_t status = 0u;
    out->det_gamma = NAN;
    if (s->aligning) {
        status = nav_align_step(n, in, w, f, m);
        if (s->aligning) {
            out->det_T = s->Ta_end; /* still aligning: outputs p = v = 0, q = [1,0,0,0] */
        }
    }
    if (!s->aligning) {
        float dt_step = dt;
        int still_before = 0;
        if (gap) {
            still_before = nav_gap_hold(n, dt);
            dt_step = n->cfg.dt_nom;
        }
        if (!(pn_isfinite(w[0]) && pn_isfinite(f[0]))) {
            out->det_T = NAN; /* no usable inertial sample: hold the state */
        } else {
            status = nav_navigate(n, w, f, m, dt_step, gap, still_before, out);
        }
    }
    nav_output(n, status, gap, w, f, out);
    s->k++;
    PN_NAV_MARK(NAV_MARK_END);
}
