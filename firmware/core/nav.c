/* nav.c - the per-sample pipeline (reference/SPEC.md 8; mirrors reference/pipeline.py _kernel line by line). */
#include "nav.h"

#include "pn_math.h"

void nav_init(nav_t *n, const params_t *p, const fu_design_t *d, const float sig[3][PN_MAX_SENSORS], float rate)
{
    n->design = *d;
    for (int c = 0; c < 3; c++)
        for (unsigned j = 0; j < d->m; j++) {
            float s = sig[c][d->sensor[j]];
            n->sig2[c][j] = s * s;
        }
    const float rel[3] = {p->fdi_rel_gyro, p->fdi_rel_acc, p->fdi_rel_mag};
    for (int c = 0; c < 3; c++) {
        n->fdi_cfg[c].enable = (uint8_t)(p->fdi_enable != 0u);
        n->fdi_cfg[c].persist = (uint16_t)p->fdi_persist;
        n->fdi_cfg[c].zq = p->fdi_threshold;
        n->fdi_cfg[c].rel = rel[c];
        fdi_reset(&n->fdi[c]);
    }
    n->g = p->gravity;
    n->det_cfg.type = (uint8_t)p->detector_type;
    n->det_cfg.window = (uint8_t)p->detector_window;
    n->det_cfg.sigma_a = p->detector_sigma_a;
    n->det_cfg.sigma_w = p->detector_sigma_g;
    n->det_cfg.gamma = p->detector_gamma;
    n->det_cfg.g = p->gravity;
    det_reset(&n->det);
    n->use_bg = (uint8_t)((p->ekf_bias_states & 1u) != 0u);
    n->use_ba = (uint8_t)((p->ekf_bias_states & 2u) != 0u);
    ekf_cfg_t *e = &n->ekf_cfg;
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
    e->use_bg = n->use_bg;
    e->use_ba = n->use_ba;
    n->rate = rate;
    n->dt_nom = 1.0f / rate;
#ifdef PARAM_INIT_MAX_S
    float init_max = p->init_max_s;
#else
    float init_max = 30.0f; /* default of init_max_s until params_gen carries it */
#endif
    /* round half up; the reference's round() (half to even) differs only at exactly .5 */
    float na = p->init_time_s * rate + 0.5f, na_max = init_max * rate + 0.5f;
    if (!(na < 4e9f)) na = 4e9f; /* absurd rates or times must not overflow the sample counts */
    if (!(na_max < 4e9f)) na_max = 4e9f;
    n->na = na < 1.0f ? 1u : (uint32_t)na;
    n->na_max = na_max < (float)n->na ? n->na : (uint32_t)na_max;
    n->init_bg = (uint8_t)(p->init_gyro_bias != 0u);
    n->init_mag = (uint8_t)(p->init_use_mag != 0u);
    n->lever = (uint8_t)(p->lever_arm_comp != 0u);
    n->lock_mode = (uint8_t)p->ekf_zupt_yaw_lock;
    n->aru = (uint8_t)(p->ekf_aru != 0u);
    n->mag_on = (uint8_t)(p->mag_enable != 0u);
#ifdef PARAM_INIT_ROW_OFFSETS
    n->use_off = (uint8_t)(p->init_row_offsets != 0u);
#else
    n->use_off = 1u; /* default of init_row_offsets until params_gen carries it */
#endif
    for (unsigned j = 0; j < FU_MAX_ROWS; j++) {
        ksum_set(&n->szg[j], 0.0f);
        ksum_set(&n->sza[j], 0.0f);
        ksum_set(&n->szm[j], 0.0f);
        n->snm[j] = 0;
        n->off_g[j] = n->off_a[j] = n->off_m[j] = 0.0f;
    }
    n->sigma_zupt = p->ekf_sigma_zupt;
    n->sigma_aru = p->ekf_sigma_aru;
    n->sigma_mag = p->mag_sigma_heading;
    n->mag_norm_param = p->mag_field_norm;
    n->mag_rn = p->mag_reject_norm;
    n->mag_rd = p->mag_reject_dip;
    n->mag_gate = p->mag_gate;
    n->mag_delay = p->mag_stance_delay;
    n->aru_min_samples = p->ekf_aru_min_still_s * rate;
    n->gap_dt = p->gap_max_periods / rate;
#ifdef PARAM_DETECTOR_ADAPT
    n->det_adapt = p->detector_adapt;
    n->det_gamma_max = p->detector_gamma_max;
#else
    n->det_adapt = 0.0f; /* defaults until params_gen carries them */
    n->det_gamma_max = 3e5f;
#endif
#ifdef PARAM_INS_ORDER
    n->ins_order = (uint8_t)p->ins_order;
#else
    n->ins_order = 0;
#endif
    n->in_low = 0;
    n->run_min = INFINITY;
    n->prev_min = NAN;
    /* state */
    for (int r = 0; r < EKF_NX; r++)
        for (int c = 0; c < EKF_NX; c++) n->ekf.P[r][c] = 0.0f;
    ekf_init(&n->ekf, e, n->dt_nom);
    for (int r = 0; r < EKF_NX; r++)
        for (int c = 0; c < EKF_NX; c++) n->ekf.P[r][c] = 0.0f; /* P is set at the end of the alignment */
    n->ins.q[0] = 1.0f;
    n->ins.q[1] = n->ins.q[2] = n->ins.q[3] = 0.0f;
    for (int i = 0; i < 3; i++) {
        n->ins.v[i] = 0.0f;
        ksum_set(&n->ins.p[i], 0.0f);
        n->ins.f_n[i] = 0.0f;
        n->bg[i] = n->ba[i] = 0.0f;
        n->w_prev[i] = NAN;
        n->what_prev[i] = NAN;
        ksum_set(&n->sf[i], 0.0f);
        ksum_set(&n->sw[i], 0.0f);
        ksum_set(&n->sm[i], 0.0f);
    }
    n->nf = n->nm = 0;
    n->mag_ref_norm = n->mag_ref_dip = NAN;
    n->stance_run = 0;
    n->mag_done = 0;
    n->aligning = 1;
    n->just_aligned = 0;
    n->Ta_end = NAN;
    n->n_align = 0;
    n->n_gaps = 0;
    n->k = 0;
    n->t_prev_us = 0;
}

static float wrap_pi(float y)
{
    while (y > PN_PI) y -= 2.0f * PN_PI;
    while (y <= -PN_PI) y += 2.0f * PN_PI;
    return y;
}

static void mag_update(nav_t *n, const float m[3], uint8_t *status)
{
    ekf_nominal_t nom = {&n->ins, n->bg, n->ba};
    float R[9], mn[3], roll, pitch, yaw;
    q_to_r(R, n->ins.q);
    ins_euler(n->ins.q, &roll, &pitch, &yaw);
    m3_mul_v(mn, R, m);
    float nrm = v3_norm(mn);
    float dip = pn_atan2f(-mn[2], sqrtf(mn[0] * mn[0] + mn[1] * mn[1]));
    float y = wrap_pi(ins_level_heading(m, roll, pitch) - yaw);
    float rv = n->sigma_mag * n->sigma_mag;
    float S = ekf_scalar_s(&n->ekf, EKF_ITH + 2, rv);
    if (fabsf(nrm - n->mag_ref_norm) > n->mag_rn || fabsf(dip - n->mag_ref_dip) > n->mag_rd ||
        y * y / S > n->mag_gate) {
        *status |= NAV_ST_MAG_REJECTED;
        return;
    }
    ekf_update_block(&n->ekf, EKF_ITH + 2, 1, rv, &y, &nom, 0, R);
    *status |= NAV_ST_MAG_USED;
}

/* A gap before this sample (SPEC 8.1), after the alignment: the state is held (the INS step uses the nominal dt),
 * the covariance grows by the process noise of the missing interval (F = I: no mechanisation ran over it).
 * Returns whether the foot was in stance before the gap. */
static int gap_hold(nav_t *n, float dt)
{
    ekf_t tmp;
    ekf_init(&tmp, &n->ekf_cfg, dt - n->dt_nom);
    for (int i = 0; i < EKF_NX; i++) n->ekf.P[i][i] += tmp.qdiag[i];
    for (int i = 0; i < 3; i++) n->what_prev[i] = NAN;
    int still_before = n->stance_run > 0u;
    n->stance_run = 0;
    n->mag_done = 0;
    return still_before;
}

/* After a gap in motion (SPEC 8.1): roll and pitch are unknown; their covariance rows and columns become
 * NAV_GAP_SIGMA_ATT^2 on the diagonal and zero elsewhere; the ZUPTs of the next stance re-level them. */
static void gap_release_tilt(ekf_t *e)
{
    for (int i = 0; i < EKF_NX; i++) {
        e->P[EKF_ITH][i] = e->P[i][EKF_ITH] = 0.0f;
        e->P[EKF_ITH + 1][i] = e->P[i][EKF_ITH + 1] = 0.0f;
    }
    e->P[EKF_ITH][EKF_ITH] = e->P[EKF_ITH + 1][EKF_ITH + 1] = NAV_GAP_SIGMA_ATT * NAV_GAP_SIGMA_ATT;
}

void nav_step(nav_t *n, const nav_input_t *in, nav_output_t *out)
{
    float dt = n->k > 0 ? (float)(in->t_us - n->t_prev_us) / 1e6f : n->dt_nom;
    n->t_prev_us = in->t_us;
    int gap = n->k > 0 && dt > n->gap_dt; /* SPEC 8.1 */
    if (gap) {
        n->n_gaps++;
        for (int i = 0; i < 3; i++) n->w_prev[i] = NAN; /* no rate derivative across the gap */
    }
    PN_NAV_MARK(NAV_MARK_START);
    /* ---- 1. fusion: gyro, rate derivative, lever arm, accel, mag */
    fdi_out_t og, oa, om;
    unsigned mrows = n->design.m;
    float zg[FU_MAX_ROWS], za[FU_MAX_ROWS], zm[FU_MAX_ROWS];
    int off = n->use_off && !n->aligning;
    for (unsigned j = 0; j < mrows; j++) {
        zg[j] = off ? in->z[NAV_CH_GYRO][j] - n->off_g[j] : in->z[NAV_CH_GYRO][j];
        za[j] = off ? in->z[NAV_CH_ACC][j] - n->off_a[j] : in->z[NAV_CH_ACC][j];
        zm[j] = off ? in->z[NAV_CH_MAG][j] - n->off_m[j] : in->z[NAV_CH_MAG][j];
    }
    /* no isolation/exclusion while aligning (the still start defines the row offsets) */
    fdi_cfg_t fc[3];
    for (int c = 0; c < 3; c++) {
        fc[c] = n->fdi_cfg[c];
        if (n->aligning) fc[c].enable = 0;
    }
    fdi_channel_step(&n->fdi[NAV_CH_GYRO], &fc[NAV_CH_GYRO], &n->design, zg, n->sig2[NAV_CH_GYRO], &og);
    const float *w = og.x;
    float dw[3] = {0.0f, 0.0f, 0.0f};
    if (pn_isfinite(w[0]) && pn_isfinite(n->w_prev[0]))
        for (int i = 0; i < 3; i++) dw[i] = (w[i] - n->w_prev[i]) / dt;
    if (n->lever && pn_isfinite(w[0])) fu_lever_arm(&n->design, za, w, dw);
    fdi_channel_step(&n->fdi[NAV_CH_ACC], &fc[NAV_CH_ACC], &n->design, za, n->sig2[NAV_CH_ACC], &oa);
    fdi_channel_step(&n->fdi[NAV_CH_MAG], &fc[NAV_CH_MAG], &n->design, zm, n->sig2[NAV_CH_MAG], &om);
    const float *f = oa.x, *m = om.x;
    v3_copy(n->w_prev, w);
    const fdi_out_t *oc[3] = {&og, &oa, &om};
    uint16_t fault = 0;
    for (int c = 0; c < 3; c++) {
        fault = (uint16_t)(fault | ((unsigned)fdi_sensor_bits(&n->fdi[c], oc[c]) << (4 * c)));
        if (oc[c]->detected) fault = (uint16_t)(fault | (1u << (12 + c)));
        out->fdi_T[c] = oc[c]->T;
    }
    out->fault = fault;
    v3_copy(out->w, w);
    v3_copy(out->f, f);
    PN_NAV_MARK(NAV_MARK_FUSION);
    uint8_t status = 0;
    out->det_gamma = NAN;
    if (n->aligning) {
        /* ---- 2. alignment: at least na samples, then until the detector sees motion (or na_max) */
        float Ta = NAN;
        if (pn_isfinite(w[0]) && pn_isfinite(f[0])) Ta = det_step(&n->det, &n->det_cfg, f, w);
        int moving = pn_isfinite(Ta) && Ta >= n->det_cfg.gamma;
        if ((n->k >= n->na && moving) || n->k >= n->na_max) {
            n->aligning = 0;
            n->just_aligned = 1;
            n->Ta_end = Ta;
            n->n_align = (uint32_t)n->k;
            float fb[3], wb[3], mb[3];
            float nf = (float)(n->nf > 0 ? n->nf : 1u);
            for (int i = 0; i < 3; i++) {
                fb[i] = ksum_value(&n->sf[i]) / nf;
                wb[i] = ksum_value(&n->sw[i]) / nf;
                mb[i] = n->nm > 0 ? ksum_value(&n->sm[i]) / (float)n->nm : NAN;
            }
            if (n->use_off && n->nf > 0) {
                /* still-start row offsets (SPEC 4): the gyro rows' mean (the rate is zero) and the accel rows'
                 * mean WLS residual (gravity lies in the range of H, the biases' parity part does not) */
                for (unsigned j = 0; j < mrows; j++) {
                    const float *h = n->design.h[j];
                    n->off_g[j] = ksum_value(&n->szg[j]) / nf;
                    n->off_a[j] = ksum_value(&n->sza[j]) / nf - (h[0] * fb[0] + h[1] * fb[1] + h[2] * fb[2]);
                }
                v3_set(wb, 0.0f, 0.0f, 0.0f);
            }
            if (n->use_off && n->nm > 0) /* magnetometer rows: the mean residual (hard-iron differences) */
                for (unsigned j = 0; j < mrows; j++)
                    if (n->snm[j] > 0) {
                        const float *h = n->design.h[j];
                        n->off_m[j] = ksum_value(&n->szm[j]) / (float)n->snm[j] - (h[0] * mb[0] + h[1] * mb[1] + h[2] * mb[2]);
                    }
            ins_align(&n->ins, fb, wb, mb, n->init_mag, n->init_bg, n->bg, &n->mag_ref_norm, &n->mag_ref_dip);
            if (n->mag_norm_param > 0.0f) n->mag_ref_norm = n->mag_norm_param;
            ekf_init(&n->ekf, &n->ekf_cfg, n->dt_nom);
        } else {
            if (pn_isfinite(w[0]) && pn_isfinite(f[0])) {
                for (int i = 0; i < 3; i++) {
                    ksum_add(&n->sf[i], f[i]);
                    ksum_add(&n->sw[i], w[i]);
                }
                for (unsigned j = 0; j < mrows; j++) {
                    float g = in->z[NAV_CH_GYRO][j], a = in->z[NAV_CH_ACC][j];
                    ksum_add(&n->szg[j], pn_isfinite(g) ? g : 0.0f);
                    ksum_add(&n->sza[j], pn_isfinite(a) ? a : 0.0f);
                }
                n->nf++;
            }
            if (pn_isfinite(m[0])) {
                for (int i = 0; i < 3; i++) ksum_add(&n->sm[i], m[i]);
                n->nm++;
                for (unsigned j = 0; j < mrows; j++)
                    if (pn_isfinite(in->z[NAV_CH_MAG][j])) {
                        ksum_add(&n->szm[j], in->z[NAV_CH_MAG][j]);
                        n->snm[j]++;
                    }
            }
            status = NAV_ST_STANCE | NAV_ST_ALIGNING;
            out->det_T = Ta;
        }
    }
    float dt_step = dt;
    int still_before = 0;
    if (gap && !n->aligning) {
        still_before = gap_hold(n, dt);
        dt_step = n->dt_nom;
    }
    if (n->aligning) {
        /* still aligning: outputs p = v = 0, q = [1,0,0,0] */
    } else if (!(pn_isfinite(w[0]) && pn_isfinite(f[0]))) {
        out->det_T = NAN; /* no usable inertial sample: hold the state */
    } else {
        /* ---- 3. INS */
        float what[3], fhat[3];
        v3_sub(what, w, n->bg);
        v3_sub(fhat, f, n->ba);
        ins_step(&n->ins, what, fhat, dt_step, n->g, n->what_prev, n->ins_order);
        v3_copy(n->what_prev, what);
        PN_NAV_MARK(NAV_MARK_INS);
        /* ---- 4. detector */
        float T;
        if (n->just_aligned) { /* pushed (raw) by the alignment, which it ended: its statistic stands (SPEC v6) */
            T = n->Ta_end;
            n->just_aligned = 0;
        } else
            T = det_step(&n->det, &n->det_cfg, fhat, what);
        out->det_T = T;
        float gam = n->det_cfg.gamma;
        if (n->det_adapt > 0.0f) {
            /* adaptive threshold (SPEC 6): c x the minimum statistic of the previous low region, clamped */
            if (pn_isfinite(n->prev_min)) {
                float a = n->det_adapt * n->prev_min;
                gam = a > n->det_cfg.gamma ? a : n->det_cfg.gamma;
                if (gam > n->det_gamma_max) gam = n->det_gamma_max;
            }
            if (pn_isfinite(T) && T < n->det_gamma_max) {
                n->in_low = 1;
                if (T < n->run_min) n->run_min = T;
            } else if (n->in_low) {
                n->in_low = 0;
                n->prev_min = n->run_min;
                n->run_min = INFINITY;
            }
        }
        out->det_gamma = gam;
        int stance = !pn_isfinite(T) || T < gam;
        if (gap && !(still_before && stance)) { /* the foot moved across the gap: its tilt is unknown */
            gap_release_tilt(&n->ekf);
            status |= NAV_ST_RELEVEL;
        }
        PN_NAV_MARK(NAV_MARK_DETECTOR);
        /* ---- 5. predict */
        float R[9];
        q_to_r(R, n->ins.q);
        if (dt_step != n->dt_nom) { /* irregular step: this step's Q from its own dt */
            ekf_cfg_t c = n->ekf_cfg;
            ekf_t tmp;
            ekf_init(&tmp, &c, dt_step);
            float save[EKF_NX];
            for (int i = 0; i < EKF_NX; i++) {
                save[i] = n->ekf.qdiag[i];
                n->ekf.qdiag[i] = tmp.qdiag[i];
            }
            ekf_predict(&n->ekf, R, n->ins.f_n, dt_step);
            for (int i = 0; i < EKF_NX; i++) n->ekf.qdiag[i] = save[i];
        } else {
            ekf_predict(&n->ekf, R, n->ins.f_n, dt_step);
        }
        PN_NAV_MARK(NAV_MARK_PREDICT);
        /* ---- 6. updates in stance */
        if (stance) {
            ekf_nominal_t nom = {&n->ins, n->bg, n->ba};
            status |= NAV_ST_STANCE | NAV_ST_ZUPT;
            n->stance_run++;
            float y3[3], Rz[9];
            for (int i = 0; i < 3; i++) y3[i] = -n->ins.v[i];
            q_to_r(Rz, n->ins.q);
            ekf_update_block(&n->ekf, EKF_IV, 3, n->sigma_zupt * n->sigma_zupt, y3, &nom, n->lock_mode, Rz);
            if (n->aru && n->use_bg && (float)n->stance_run > n->aru_min_samples) { /* ARU in long stances only */
                for (int i = 0; i < 3; i++) y3[i] = w[i] - n->bg[i];
                ekf_update_block(&n->ekf, EKF_IBG, 3, n->sigma_aru * n->sigma_aru, y3, &nom, 0, R);
            }
            if (n->mag_on && !n->mag_done && n->stance_run > n->mag_delay && pn_isfinite(m[0]) &&
                pn_isfinite(n->mag_ref_norm)) {
                n->mag_done = 1;
                mag_update(n, m, &status);
            }
        } else {
            n->stance_run = 0;
            n->mag_done = 0;
        }
        PN_NAV_MARK(NAV_MARK_UPDATE);
    }
    /* ---- 7. output */
    if (gap) status |= NAV_ST_GAP;
    out->status = status;
    out->stance = (uint8_t)((status & NAV_ST_STANCE) != 0u);
    ins_pos(&n->ins, out->p);
    v3_copy(out->v, n->ins.v);
    for (int i = 0; i < 4; i++) out->q[i] = n->ins.q[i];
    v3_copy(out->bg, n->bg);
    v3_copy(out->ba, n->ba);
    for (int i = 0; i < EKF_NX; i++) out->P_diag[i] = n->ekf.P[i][i];
    n->k++;
    PN_NAV_MARK(NAV_MARK_END);
}
