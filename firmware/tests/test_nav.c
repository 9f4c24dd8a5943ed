/* cmocka: the navigation modules on their own with asserted numbers - pyramid geometry and LS/WLS fusion, FDI
 * exclusion persistence, calibration application and geometry, quaternion helpers, compensated summation, the
 * whole per-sample pipeline on a still and on a rotating input and across gaps; the sub-blocks of nav_step (SPEC 8.2)
 * against the reference's sub-blocks (golden/fixtures_nav.h). (Blocks' reference agreement: test_golden.c.) */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include <cmocka.h>

#include "calib.h"
#include "fdi.h"
#include "golden/fixtures_nav.h"
#include "fusion.h"
#include "nav.h"
#include "pn_math.h"

static const float DEG = PN_PI / 180.0f;

static void pyramid_design(fu_design_t *d, int mode)
{
    float C[4][9], r[4][3];
    fu_pyramid(C, r, 4, 35.26439f * DEG, 45.0f * DEG, 0.012f, 0.0f);
    fu_design_build(d, 4, mode, (const float (*)[9])C, (const float (*)[3])r);
}

static void test_pyramid_paper_h(void **state)
{
    (void)state;
    fu_design_t d;
    pyramid_design(&d, FU_PAPER);
    assert_int_equal(d.m, 4);
    /* every entry of the paper-mode H is +-sqrt(3)/3 at the optimal tilt, and H^T H = 4/3 I */
    for (int j = 0; j < 4; j++) {
        for (int k = 0; k < 3; k++) {
            assert_true(fabsf(fabsf(d.h[j][k]) - 0.57735027f) < 1e-5f);
        }
    }
    for (int a = 0; a < 3; a++) {
        for (int b = 0; b < 3; b++) {
            float s = 0.0f;
            for (int j = 0; j < 4; j++) {
                s += d.h[j][a] * d.h[j][b];
            }
            assert_true(fabsf(s - (a == b ? 4.0f / 3.0f : 0.0f)) < 1e-5f);
        }
    }
    /* the paper's eq. (2) sign pattern for beta = 45 deg */
    const float sgn[4][3] = {{1, 1, 1}, {-1, 1, 1}, {-1, -1, 1}, {1, -1, 1}};
    for (int j = 0; j < 4; j++) {
        for (int k = 0; k < 3; k++) {
            assert_true(d.h[j][k] * sgn[j][k] > 0.0f);
        }
    }
    /* lever arms: 12 mm from the axis at the face azimuths */
    assert_true(fabsf(d.r[0][0] - 0.012f * cosf(45.0f * DEG)) < 1e-7f);
    assert_true(fabsf(d.r[2][1] + 0.012f * sinf(45.0f * DEG)) < 1e-7f);
}

static void test_ls_wls_recover_vector(void **state)
{
    (void)state;
    fu_design_t d;
    pyramid_design(&d, FU_TRIAD);
    assert_int_equal(d.m, 12);
    const float x[3] = {1.5f, -2.0f, 9.81f};
    float z[12], w[12], got[3];
    for (unsigned j = 0; j < d.m; j++) {
        z[j] = v3_dot(d.h[j], x);
        w[j] = 1.0f;
    }
    assert_int_equal(fu_wls(&d, z, w, 0x0FFFu, got), 0);
    for (int i = 0; i < 3; i++) {
        assert_true(fabsf(got[i] - x[i]) < 1e-5f);
    }
    /* WLS: a badly biased sensor with a tiny weight hardly moves the estimate, with equal weights it does */
    for (unsigned j = 0; j < d.m; j++) {
        if (d.sensor[j] == 1) {
            z[j] += 0.4f;
            w[j] = 1e-6f;
        }
    }
    assert_int_equal(fu_wls(&d, z, w, 0x0FFFu, got), 0);
    for (int i = 0; i < 3; i++) {
        assert_true(fabsf(got[i] - x[i]) < 1e-5f);
    }
    for (unsigned j = 0; j < d.m; j++) {
        w[j] = 1.0f;
    }
    assert_int_equal(fu_wls(&d, z, w, 0x0FFFu, got), 0);
    float e = 0.0f;
    for (int i = 0; i < 3; i++) {
        e += fabsf(got[i] - x[i]);
    }
    assert_true(e > 0.05f);
    /* paper mode with two sensors is rank deficient */
    pyramid_design(&d, FU_PAPER);
    assert_int_equal(fu_wls(&d, z, w, 0x3u, got), -1);
    assert_true(isnan(got[0]));
    assert_int_equal(fu_wls(&d, z, w, 0x7u, got), 0); /* three faces determine the vector */
}

static void test_fdi_excludes_dead_sensor_after_persist(void **state)
{
    (void)state;
    fu_design_t d;
    pyramid_design(&d, FU_TRIAD);
    fdi_cfg_t c = {.enable = 1, .persist = 5, .zq = 4.75f, .rel = 0.0f};
    fdi_state_t s;
    fdi_reset(&s);
    float sig2[12], z[12];
    for (int j = 0; j < 12; j++) {
        sig2[j] = 0.01f * 0.01f;
    }
    const float x[3] = {0.1f, 0.2f, -0.3f};
    for (int k = 0; k < 8; k++) {
        for (unsigned j = 0; j < d.m; j++) {
            z[j] = v3_dot(d.h[j], x) + (d.sensor[j] == 3 ? 0.5f : 0.0f);
        }
        fdi_out_t o;
        fdi_channel_step(&s, &c, &d, z, sig2, &o);
        /* isolated on 5 consecutive samples, then excluded: afterwards the rest is consistent (no detection) */
        assert_int_equal(o.detected, k < 5);
        assert_int_equal(o.isolated, k < 5 ? 3 : -1);
        assert_int_equal(s.excluded, k >= 4 ? 0x8 : 0x0);
        for (int i = 0; i < 3; i++) {
            assert_true(fabsf(o.x[i] - x[i]) < 1e-4f); /* fused without sensor 3 */
        }
        assert_int_equal(o.rows, 9);
        assert_int_equal(fdi_sensor_bits(&s, &o), 0x8);
    }
    /* once excluded the sensor stays out even when it looks healthy again */
    for (unsigned j = 0; j < d.m; j++) {
        z[j] = v3_dot(d.h[j], x);
    }
    fdi_out_t o;
    fdi_channel_step(&s, &c, &d, z, sig2, &o);
    assert_int_equal(o.detected, 0);
    assert_int_equal(s.excluded, 0x8);
    assert_int_equal(o.rows, 9);
    /* Wilson-Hilferty closed form d (1 - 2/(9d) + zq sqrt(2/(9d)))^3 (SPEC 3), values computed in double */
    assert_true(fabsf(fdi_chi2_threshold(1, 4.75f) - 27.460220f) < 1e-4f);
    assert_true(fabsf(fdi_chi2_threshold(9, 4.75f) - 45.931887f) < 1e-4f);
}

/* The channel step's cache (w1, H^T W1 H, the repeated-input memo) changes no result: a state that keeps it and one
 * whose cache is dropped before every step give the same bits and the same counters and exclusions, through repeated
 * inputs, sig2 changed in place, non-uniform sig2, suspect and NaN rows, a fault that is isolated then excluded, and
 * configuration changes. */
static void test_fdi_cache_changes_no_result(void **state)
{
    (void)state;
    fu_design_t d;
    pyramid_design(&d, FU_TRIAD);
    fdi_cfg_t c = {.enable = 1, .persist = 5, .zq = 4.75f, .rel = 0.02f};
    fdi_state_t a, b;
    fdi_reset(&a);
    fdi_reset(&b);
    float sig2[12], z[12];
    for (int j = 0; j < 12; j++) {
        sig2[j] = 0.01f * 0.01f;
    }
    int hits = 0, isolated = 0;
    for (int k = 0; k < 60; k++) {
        const float x[3] = {0.1f + 0.01f * (float)k, 0.2f - 0.003f * (float)k, -0.3f};
        if (k % 3 != 2) { /* every third step repeats the previous input bit for bit */
            for (unsigned j = 0; j < d.m; j++) {
                z[j] = v3_dot(d.h[j], x) + 1e-3f * (float)((j * 7u + (unsigned)k * 3u) % 5u) - 2e-3f;
                if (k >= 30 && k < 45 && d.sensor[j] == 2) {
                    z[j] += 0.5f; /* a fault on sensor 2: isolated, excluded after `persist` steps */
                }
            }
        }
        if (k == 12) {
            z[4] = NAN;
        }
        if (k == 20) {
            sig2[7] = 4.0f * sig2[7]; /* changed in place: non-uniform weights from here */
        }
        if (k == 50) {
            c.rel = 0.05f;
        }
        c.enable = (uint8_t)(k < 24 || k > 27);
        uint16_t drop = (k >= 15 && k < 18) ? 0x0007u : 0u;
        b.cache.valid = 0;
        b.cache.memo_ok = 0;
        int hit = a.cache.memo_ok && k % 3 == 2;
        fdi_out_t oa, ob;
        fdi_channel_step_drop(&a, &c, &d, z, sig2, drop, &oa);
        fdi_channel_step_drop(&b, &c, &d, z, sig2, drop, &ob);
        hits += hit;
        isolated += oa.isolated >= 0;
        assert_memory_equal(oa.x, ob.x, sizeof oa.x);
        assert_memory_equal(&oa.T, &ob.T, sizeof oa.T);
        assert_int_equal(oa.valid, ob.valid);
        assert_int_equal(oa.detected, ob.detected);
        assert_int_equal(oa.isolated, ob.isolated);
        assert_int_equal(oa.rows, ob.rows);
        assert_memory_equal(a.counter, b.counter, sizeof a.counter);
        assert_int_equal(a.excluded, b.excluded);
    }
    assert_true(hits >= 10);       /* the memo was exercised */
    assert_true(isolated >= 5);    /* and the isolation path */
    assert_int_equal(a.excluded, 0x4);
}

/* Rows from triads: the triad design's plain copy gives what the row map (sensor, axis) says, for 1-4 sensors. */
static void test_rows_from_triads_follow_the_row_map(void **state)
{
    (void)state;
    float C[4][9], r[4][3], s[4][3], z[12];
    fu_pyramid(C, r, 4, 35.26439f * DEG, 45.0f * DEG, 0.012f, 0.0f);
    for (int i = 0; i < 4; i++) {
        for (int a = 0; a < 3; a++) {
            s[i][a] = (float)(10 * i + a) + 0.5f;
        }
    }
    for (int n = 1; n <= 4; n++) {
        for (int mode = 0; mode < 2; mode++) {
            fu_design_t d;
            fu_design_build(&d, n, mode, (const float (*)[9])C, (const float (*)[3])r);
            for (int j = 0; j < 12; j++) {
                z[j] = -1.0f;
            }
            fu_rows_from_triads(&d, (const float (*)[3])s, z);
            assert_int_equal(d.m, mode == (int)FU_TRIAD ? 3 * n : n);
            for (unsigned j = 0; j < d.m; j++) {
                assert_true(z[j] == s[d.sensor[j]][d.axis[j]]);
            }
            for (unsigned j = d.m; j < 12; j++) {
                assert_true(z[j] == -1.0f); /* nothing past the design's rows */
            }
        }
    }
}

static void test_calib_apply_and_geometry(void **state)
{
    (void)state;
    calib_t c;
    calib_clear(&c);
    const int16_t raw[3] = {2048, -1024, 0};
    float out[3];
    calib_apply(&c, 0, CAL_ACC, raw, 2048.0f / 9.80665f, out); /* no calibration: counts / lsb */
    assert_true(fabsf(out[0] - 9.80665f) < 1e-5f && fabsf(out[1] + 4.903325f) < 1e-5f && out[2] == 0.0f);
    c.valid = 1;
    c.blob.n_sensors = 2;
    proto_calib_sensor_t *s = &c.blob.sensor[1];
    const float M[9] = {1.01f, 0.02f, 0.0f, 0.0f, 0.99f, 0.0f, 0.0f, 0.0f, 1.0f};
    memcpy(s->accel_matrix, M, sizeof M);
    s->accel_bias[0] = 0.1f;
    s->q_sb[0] = 0.70710678f;
    s->q_sb[3] = 0.70710678f; /* 90 deg about z */
    s->lever_arm[1] = 0.02f;
    calib_apply(&c, 1, CAL_ACC, raw, 2048.0f / 9.80665f, out);
    /* M (v - b) */
    assert_true(fabsf(out[0] - (1.01f * (9.80665f - 0.1f) + 0.02f * -4.903325f)) < 1e-4f);
    assert_true(fabsf(out[1] - 0.99f * -4.903325f) < 1e-4f);
    assert_true(fabsf(calib_apply_z(&c, 1, CAL_ACC, 300, 10.0f) - 30.0f) < 1e-5f);
    /* geometry from q_sb / lever arms */
    c.blob.sensor[0].q_sb[0] = 1.0f;
    params_t p;
    params_defaults(&p);
    float C[4][9], r[4][3];
    calib_geometry(&c, &p, 2, 0.0f, C, r);
    assert_true(fabsf(C[1][1] + 1.0f) < 1e-6f && fabsf(C[1][3] - 1.0f) < 1e-6f); /* Rz(90): x -> y */
    assert_true(r[1][1] == 0.02f);
    /* three sensors but a two-sensor calibration: nominal pyramid */
    calib_geometry(&c, &p, 3, 0.0f, C, r);
    assert_true(fabsf(C[0][8] - cosf(0.5f * PN_PI - 35.26439f * DEG)) < 1e-6f);
    /* one sensor, no calibration: the orthogonal single IMU */
    calib_clear(&c);
    calib_geometry(&c, &p, 1, 0.0f, C, r);
    assert_true(C[0][0] == 1.0f && C[0][4] == 1.0f && C[0][8] == 1.0f && C[0][1] == 0.0f);
    /* WLS weights: calibration noise only with fusion_mode 1 */
    c.valid = 1;
    c.blob.n_sensors = 1;
    c.blob.sensor[0].noise[1] = 0.004f;
    assert_true(calib_sigma(&c, &p, 0, CAL_GYRO) == p.fusion_sigma_gyro);
    p.fusion_mode = 1;
    assert_true(calib_sigma(&c, &p, 0, CAL_GYRO) == 0.004f);
}

static void test_quaternion_helpers(void **state)
{
    (void)state;
    /* q_exp of a 90 deg z rotation (libm branch) and of a small step (series branch) */
    float q[4], phi[3] = {0.0f, 0.0f, 0.5f * PN_PI};
    q_exp(q, phi);
    assert_true(fabsf(q[0] - 0.70710678f) < 1e-6f && fabsf(q[3] - 0.70710678f) < 1e-6f);
    float small[3] = {0.01f, -0.02f, 0.005f}, qs[4];
    q_exp(qs, small);
    float th = v3_norm(small);
    assert_true(fabsf(qs[0] - cosf(0.5f * th)) < 1e-7f);
    assert_true(fabsf(qs[1] - sinf(0.5f * th) * small[0] / th) < 1e-8f);
    /* R(q) of the 90 deg z rotation maps x to y */
    float R[9], x[3] = {1.0f, 0.0f, 0.0f}, y[3];
    q_to_r(R, q);
    m3_mul_v(y, R, x);
    assert_true(fabsf(y[0]) < 1e-6f && fabsf(y[1] - 1.0f) < 1e-6f);
    /* Euler round trip */
    float qe[4], ro, pi, ya;
    q_from_euler(qe, 0.1f, -0.2f, 1.3f);
    ins_euler(qe, &ro, &pi, &ya);
    assert_true(fabsf(ro - 0.1f) < 1e-6f && fabsf(pi + 0.2f) < 1e-6f && fabsf(ya - 1.3f) < 1e-6f);
}

static void test_compensated_sum(void **state)
{
    (void)state;
    /* 200k steps of 1 mm from 100 m: plain float32 drifts by centimetres, the compensated sum stays exact */
    pn_ksum_t s;
    ksum_set(&s, 100.0f);
    float plain = 100.0f;
    for (int i = 0; i < 200000; i++) {
        ksum_add(&s, 0.001f);
        plain += 0.001f;
    }
    double want = 100.0 + 200000.0 * (double)0.001f;
    assert_true(fabs((double)ksum_value(&s) - want) < 3.1e-5); /* within one float32 ulp at 300 m */
    assert_true(fabs((double)plain - want) > 1e-2);
}


static void test_own_trig_accuracy(void **state)
{
    (void)state;
    /* the core's sin/cos/atan2/asin against double libm: within ~2 ulp over the ranges the core uses */
    double es = 0, ec = 0, ea = 0, ei = 0;
    for (int i = -200000; i <= 200000; i++) {
        float x = (float)i * 5e-5f; /* [-10, 10] rad */
        es = fmax(es, fabs((double)pn_sinf(x) - sin((double)x)));
        ec = fmax(ec, fabs((double)pn_cosf(x) - cos((double)x)));
    }
    for (int i = 0; i < 400; i++) {
        for (int j = 0; j < 400; j++) {
            float y = (float)(i - 200) * 0.37f + 0.001f, x = (float)(j - 200) * 0.29f - 0.002f;
            ea = fmax(ea, fabs((double)pn_atan2f(y, x) - atan2((double)y, (double)x)));
        }
    }
    for (int i = -100000; i <= 100000; i++) {
        float x = (float)i * 1e-5f;
        ei = fmax(ei, fabs((double)pn_asinf(x) - asin((double)x)));
    }
    print_message("trig max abs error: sin %.3g cos %.3g atan2 %.3g asin %.3g\n", es, ec, ea, ei);
    assert_true(es < 2.5e-7 && ec < 2.5e-7);
    assert_true(ea < 5e-7 && ei < 5e-7);
    assert_true(pn_atan2f(0.0f, -1.0f) == PN_PI && pn_atan2f(-1.0f, 0.0f) == -0.5f * PN_PI);
    assert_true(isnan(pn_asinf(1.5f)) && isnan(pn_atan2f(NAN, 1.0f)));
}

static void nav_default(nav_t *nv, int mode)
{
    params_t p;
    params_defaults(&p);
    fu_design_t d;
    pyramid_design(&d, mode);
    float sig[3][4];
    for (int i = 0; i < 4; i++) {
        sig[0][i] = p.fusion_sigma_gyro;
        sig[1][i] = p.fusion_sigma_acc;
        sig[2][i] = p.fusion_sigma_mag;
    }
    nav_init(nv, &p, &d, (const float (*)[4])sig, 1000.0f);
}

static void rows_for(const nav_t *nv, const float f_b[3], const float w_b[3], nav_input_t *in)
{
    const fu_design_t *d = &nv->cfg.design;
    for (unsigned j = 0; j < d->m; j++) {
        in->z[NAV_CH_ACC][j] = v3_dot(d->h[j], f_b);
        in->z[NAV_CH_GYRO][j] = v3_dot(d->h[j], w_b);
        in->z[NAV_CH_MAG][j] = NAN;
    }
    for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
        in->st[i] = in->mst[i] = 0u; /* stream status: all good */
    }
}

static nav_t nv;

static void test_pipeline_still_then_yaw_rotation(void **state)
{
    (void)state;
    nav_default(&nv, FU_TRIAD);
    nav_input_t in;
    nav_output_t o;
    const float f_still[3] = {0.0f, 0.0f, 9.81f}, w0[3] = {0.0f, 0.0f, 0.0f};
    /* 2 s still: alignment lasts init_time_s, then continues until motion (none): stance, no drift */
    for (int k = 0; k < 2000; k++) {
        in.t_us = 1000u * (uint64_t)k;
        rows_for(&nv, f_still, w0, &in);
        nav_step(&nv, &in, &o);
        assert_int_equal(o.stance, 1);
    }
    assert_true(nv.st.aligning == 1);
    assert_true(o.status & NAV_ST_ALIGNING);
    /* a 0.5 rad/s yaw rotation in place starts the navigation; after 1 s the heading moved 0.5 rad */
    const float w_yaw[3] = {0.0f, 0.0f, 0.5f};
    for (int k = 2000; k < 3000; k++) {
        in.t_us = 1000u * (uint64_t)k;
        rows_for(&nv, f_still, w_yaw, &in);
        nav_step(&nv, &in, &o);
    }
    assert_int_equal(nv.st.aligning, 0);
    /* the alignment ends at the first sample whose W = 3 window's statistic exceeds gamma: with the default
     * gamma (1.5e4) the first rotating sample already does, though its window still holds two still samples */
    assert_int_equal(nv.st.n_align, 2000);
    float ro, pi, ya;
    ins_euler(o.q, &ro, &pi, &ya);
    assert_true(fabsf(ya - 0.4995f) < 2e-3f); /* 999-1000 rotating samples integrated */
    assert_true(fabsf(ro) < 1e-4f && fabsf(pi) < 1e-4f);
    /* gravity exactly cancelled: the position stays put */
    for (int i = 0; i < 3; i++) {
        assert_true(fabsf(o.p[i]) < 1e-3f);
    }
    assert_true(o.P_diag[EKF_ITH + 2] > 0.0f);
    assert_true(!isnan(o.det_T) && o.det_T > nv.cfg.det_cfg.gamma); /* rotating: the detector sees motion */
    assert_int_equal(o.stance, 0);
}

static void test_pipeline_invalid_inertial_sample_holds_state(void **state)
{
    (void)state;
    nav_default(&nv, FU_PAPER);
    nav_input_t in;
    nav_output_t o;
    const float f_b[3] = {0.0f, 0.0f, 9.81f}, w_b[3] = {0.0f, 0.0f, 0.5f};
    for (int k = 0; k < 700; k++) { /* 0.5 s still, then rotation: navigation starts at 500 */
        in.t_us = 1000u * (uint64_t)k;
        rows_for(&nv, f_b, k < 500 ? (const float[3]){0, 0, 0} : w_b, &in);
        nav_step(&nv, &in, &o);
    }
    float q_before[4];
    memcpy(q_before, o.q, sizeof q_before);
    /* two faces missing in paper mode: no fused rate, the state is held and the sample is not a stance */
    in.t_us = 700000u;
    rows_for(&nv, f_b, w_b, &in);
    in.z[NAV_CH_GYRO][0] = in.z[NAV_CH_GYRO][1] = NAN;
    nav_step(&nv, &in, &o);
    assert_true(isnan(o.w[0]));
    assert_int_equal(o.stance, 0);
    assert_memory_equal(o.q, q_before, sizeof q_before);
}

/* SPEC 8.1: a gap (more than gap_max_periods nominal periods between samples) is not integrated through: the
 * state is held, the covariance grows by the process noise of the missing time, the sample is flagged GAP; when
 * the foot moved across it, roll/pitch are re-opened (RELEVEL); still on both sides, the attitude is kept. */
static void test_pipeline_gap_holds_state(void **state)
{
    (void)state;
    nav_default(&nv, FU_TRIAD);
    nav_input_t in;
    nav_output_t o;
    const float f_b[3] = {0.0f, 0.0f, 9.81f}, w0[3] = {0.0f, 0.0f, 0.0f}, w_b[3] = {0.0f, 0.0f, 0.5f};
    uint64_t t = 0;
    for (int k = 0; k < 700; k++, t += 1000u) { /* 0.5 s still, then rotating: navigating, not in stance */
        in.t_us = t;
        rows_for(&nv, f_b, k < 500 ? w0 : w_b, &in);
        nav_step(&nv, &in, &o);
    }
    assert_int_equal(nv.st.aligning, 0);
    assert_int_equal(o.stance, 0);
    float ro, pi, y0, y1;
    ins_euler(o.q, &ro, &pi, &y0);
    float pv = o.P_diag[EKF_IV], patt = o.P_diag[EKF_ITH];
    t += 2000000u; /* 2 s of samples lost */
    in.t_us = t;
    rows_for(&nv, f_b, w_b, &in);
    nav_step(&nv, &in, &o);
    assert_true(o.status & NAV_ST_GAP);
    assert_true(o.status & NAV_ST_RELEVEL);
    assert_int_equal(nv.st.n_gaps, 1);
    ins_euler(o.q, &ro, &pi, &y1);
    assert_true(fabsf(y1 - y0 - 0.5f * 1e-3f) < 1e-4f); /* one nominal step, not 2 s x 0.5 rad/s */
    float q_acc = nv.cfg.ekf_cfg.acc_psd * nv.cfg.ekf_cfg.acc_psd;
    assert_true(o.P_diag[EKF_IV] - pv > 0.99f * q_acc * 1.999f);  /* Q of the missing 2 s */
    assert_true(o.P_diag[EKF_IV] - pv < 1.01f * q_acc * 2.0f + 1e-4f);
    assert_true(fabsf(o.P_diag[EKF_ITH] - NAV_GAP_SIGMA_ATT * NAV_GAP_SIGMA_ATT) < 1e-3f && patt < 1e-3f);
    /* a sample at the nominal interval is no gap */
    t += 1000u;
    in.t_us = t;
    nav_step(&nv, &in, &o);
    assert_false(o.status & (NAV_ST_GAP | NAV_ST_RELEVEL));
    /* still before and after a gap: flagged, but the attitude and its covariance are kept */
    for (int k = 0; k < 500; k++) {
        t += 1000u;
        in.t_us = t;
        rows_for(&nv, f_b, w0, &in);
        nav_step(&nv, &in, &o);
    }
    assert_int_equal(o.stance, 1);
    patt = o.P_diag[EKF_ITH];
    t += 300000u;
    in.t_us = t;
    nav_step(&nv, &in, &o);
    assert_true(o.status & NAV_ST_GAP);
    assert_false(o.status & NAV_ST_RELEVEL);
    assert_true(o.P_diag[EKF_ITH] < 2.0f * patt + 1e-6f);
    assert_int_equal(nv.st.n_gaps, 2);
}

/* ---- the sub-blocks of nav_step against reference/pipeline.py's (golden/fixtures_nav.h, SPEC 8.2).
 * The reference runs in float64 from the same float32 inputs; the C sub-blocks in float32. Tolerances are
 * |c - ref| <= atol + rtol |ref| per quantity: rtol 1e-5 (~100 float32 ulps) where a few dozen operations
 * separate input and output; atol from the scale of the quantity times ~1e-6 where a difference of two large
 * terms (accel offsets: 9.8 - 9.8) or a Kalman update with S ~ 1e-5 amplifies the rounding. The observed
 * max |err|/tol is printed (0.03-0.15 when written: 7-30x margin). Integer outputs (status bits, counters) are
 * compared exactly. */
static double max_err;

static void near(double got, double ref, double atol, double rtol, const char *what, int i)
{
    if (got == ref || (isnan(got) && isnan(ref))) {
        return; /* equal, infinities included */
    }
    double e = fabs(got - ref);
    double tol = atol + rtol * fabs(ref);
    if (e / tol > max_err) {
        max_err = e / tol;
    }
    if (!(e <= tol)) {
        fail_msg("%s[%d]: C %.9g, reference %.9g (|diff| %.3g > %.3g)", what, i, got, ref, e, tol);
    }
}

static void near_v(const float *got, const double *ref, int n, double atol, double rtol, const char *what)
{
    for (int i = 0; i < n; i++) {
        near((double)got[i], ref[i], atol, rtol, what, i);
    }
}

/* the fixtures' configuration: params.yaml defaults with gen.py's NAV_OVERRIDES, triad pyramid, G_NAV_RATE */
static void nav_fixture(nav_t *n)
{
    params_t p;
    params_defaults(&p);
    p.detector_adapt = G_NAV_DETECTOR_ADAPT;
    p.ekf_aru_min_still_s = G_NAV_EKF_ARU_MIN_STILL_S;
    p.mag_enable = G_NAV_MAG_ENABLE;
    p.mag_stance_delay = G_NAV_MAG_STANCE_DELAY;
    p.mag_reject_norm = G_NAV_MAG_REJECT_NORM;
    fu_design_t d;
    pyramid_design(&d, FU_TRIAD);
    float sig[3][4];
    for (int i = 0; i < 4; i++) {
        sig[0][i] = p.fusion_sigma_gyro;
        sig[1][i] = p.fusion_sigma_acc;
        sig[2][i] = p.fusion_sigma_mag;
    }
    nav_init(n, &p, &d, (const float (*)[4])sig, G_NAV_RATE);
    max_err = 0.0;
}

static void set_nominal(nav_t *n, const float q[4], const float v[3], const float p[3], const float bg[3],
                        const float ba[3], const float P[EKF_NX * EKF_NX])
{
    nav_state_t *s = &n->st;
    for (int i = 0; i < 4; i++) {
        s->ins.q[i] = q[i];
    }
    for (int i = 0; i < 3; i++) {
        s->ins.v[i] = v[i];
        ksum_set(&s->ins.p[i], p[i]);
        s->bg[i] = bg[i];
        s->ba[i] = ba[i];
    }
    for (int r = 0; r < EKF_NX; r++) {
        for (int c = 0; c < EKF_NX; c++) {
            s->ekf.P[r][c] = P[EKF_NX * r + c];
        }
    }
}

static void near_P(const nav_t *n, const double *ref, double atol, double rtol, const char *what)
{
    for (int r = 0; r < EKF_NX; r++) {
        for (int c = 0; c < EKF_NX; c++) {
            near((double)n->st.ekf.P[r][c], ref[EKF_NX * r + c], atol, rtol, what, EKF_NX * r + c);
        }
    }
}

static void test_sub_detector_threshold(void **state)
{
    (void)state;
    nav_fixture(&nv);
    for (int k = 0; k < G_NTH_K; k++) {
        near((double)nav_detector_threshold(&nv, g_nth_T[k]), g_nth_gam[k], 0.0, 1e-6, "gamma", k);
    }
    assert_int_equal(nv.st.in_low, (int)g_nth_end[0]);
    near((double)nv.st.run_min, g_nth_end[1], 0.0, 1e-6, "run_min", 0);
    near((double)nv.st.prev_min, g_nth_end[2], 0.0, 1e-6, "prev_min", 0);
    print_message("detector_threshold: max |err|/tol %.3f\n", max_err);
}

static void test_sub_align_accumulate_finish(void **state)
{
    (void)state;
    nav_fixture(&nv);
    nv.cfg.design.m = G_NAL_M;
    for (int j = 0; j < G_NAL_M; j++) {
        for (int i = 0; i < 3; i++) {
            nv.cfg.design.h[j][i] = g_nal_H[3 * j + i];
        }
    }
    nav_input_t in;
    memset(&in, 0, sizeof in);
    for (int k = 0; k < G_NAL_N; k++) {
        for (int j = 0; j < G_NAL_M; j++) {
            in.z[NAV_CH_GYRO][j] = g_nal_zg[G_NAL_M * k + j];
            in.z[NAV_CH_ACC][j] = g_nal_za[G_NAL_M * k + j];
            in.z[NAV_CH_MAG][j] = g_nal_zm[G_NAL_M * k + j];
        }
        nav_align_accumulate(&nv, &in, &g_nal_w[3 * k], &g_nal_f[3 * k], &g_nal_m[3 * k]);
    }
    nv.st.k = G_NAL_N;
    nav_align_finish(&nv);
    assert_int_equal(nv.st.nf, g_nal_counts[0]);
    assert_int_equal(nv.st.nm, g_nal_counts[1]);
    assert_int_equal(nv.st.n_align, g_nal_counts[2]);
    assert_int_equal(nv.st.aligning, 0);
    near_v(nv.st.off_g, &g_nal_off[0], G_NAL_M, 1e-7, 1e-5, "off_g");
    near_v(nv.st.off_a, &g_nal_off[G_NAL_M], G_NAL_M, 1e-5, 1e-5, "off_a");   /* 9.8 - 9.8: atol 1e-6 x 10 */
    near_v(nv.st.off_m, &g_nal_off[2 * G_NAL_M], G_NAL_M, 5e-5, 1e-5, "off_m"); /* 45 uT scale */
    near_v(nv.st.ins.q, g_nal_q, 4, 1e-6, 0.0, "q0");
    near_v(nv.st.bg, g_nal_bg, 3, 1e-8, 1e-5, "bg0");
    near((double)nv.st.mag_ref_norm, g_nal_ref[0], 0.0, 1e-5, "mag_ref_norm", 0);
    near((double)nv.st.mag_ref_dip, g_nal_ref[1], 1e-6, 0.0, "mag_ref_dip", 0);
    for (int i = 0; i < EKF_NX; i++) {
        near((double)nv.st.ekf.P[i][i], g_nal_Pdiag[i], 0.0, 1e-6, "P0", i);
    }
    print_message("align_accumulate/finish: max |err|/tol %.3f\n", max_err);
}

static void test_sub_aiding_scheduler(void **state)
{
    (void)state;
    nav_fixture(&nv);
    set_nominal(&nv, g_nai_q0, g_nai_v0, g_nai_p0, g_nai_bg0, g_nai_ba0, g_nai_P0);
    nv.st.mag_ref_norm = g_nai_ref[0];
    nv.st.mag_ref_dip = g_nai_ref[1];
    int used = 0, rejected = 0;
    for (int k = 0; k < G_NAI_K; k++) {
        float R[9];
        q_to_r(R, nv.st.ins.q);
        uint8_t st = nav_aiding(&nv, g_nai_stance[k], &g_nai_w[3 * k], &g_nai_m[3 * k], R);
        assert_int_equal(st, g_nai_status[k]);
        used += (st & NAV_ST_MAG_USED) != 0;
        rejected += (st & NAV_ST_MAG_REJECTED) != 0;
    }
    assert_true(used >= 1 && rejected >= 1); /* the fixture exercises both outcomes of the heading update */
    assert_int_equal(nv.st.stance_run, g_nai_end[0]);
    assert_int_equal(nv.st.mag_done, g_nai_end[1]);
    float p[3];
    ins_pos(&nv.st.ins, p);
    near_v(nv.st.ins.q, g_nai_q, 4, 2e-6, 0.0, "q");
    near_v(nv.st.ins.v, g_nai_v, 3, 1e-6, 0.0, "v");
    near_v(p, g_nai_p, 3, 1e-6, 1e-6, "p");
    near_v(nv.st.bg, g_nai_bg, 3, 1e-8, 1e-4, "bg");
    near_v(nv.st.ba, g_nai_ba, 3, 1e-6, 1e-4, "ba");
    near_P(&nv, g_nai_P, 1e-9, 1e-3, "P"); /* entries down to ~1e-8 after the updates */
    print_message("aiding (zupt/aru/mag): max |err|/tol %.3f\n", max_err);
}

static void test_sub_propagate_predict(void **state)
{
    (void)state;
    nav_fixture(&nv);
    set_nominal(&nv, g_npp_q0, g_npp_v0, g_npp_p0, g_npp_bg0, g_npp_ba0, g_npp_P0);
    v3_copy(nv.st.what_prev, g_npp_wp);
    float what[3], fhat[3], R[9], p[3];
    nav_propagate(&nv, g_npp_w, g_npp_f, g_npp_dt, what, fhat);
    nav_predict(&nv, g_npp_dt, R);
    ins_pos(&nv.st.ins, p);
    near_v(nv.st.ins.q, g_npp_q, 4, 1e-6, 0.0, "q");
    near_v(nv.st.ins.v, g_npp_v, 3, 1e-6, 1e-5, "v");
    near_v(p, g_npp_p, 3, 1e-6, 1e-6, "p");
    near_v(nv.st.ins.f_n, g_npp_fn, 3, 1e-5, 1e-5, "f_n");
    near_v(R, g_npp_R, 9, 1e-6, 0.0, "R");
    near_P(&nv, g_npp_P, 1e-10, 1e-5, "P");
    print_message("propagate/predict: max |err|/tol %.3f\n", max_err);
}

static void test_sub_gap_hold_release(void **state)
{
    (void)state;
    nav_fixture(&nv);
    static const float zero3[3] = {0.0f, 0.0f, 0.0f}, q1[4] = {1.0f, 0.0f, 0.0f, 0.0f};
    set_nominal(&nv, q1, zero3, zero3, zero3, zero3, g_ngp_P0);
    nv.st.stance_run = 3;
    assert_int_equal(nav_gap_hold(&nv, g_ngp_dt), G_NGP_STILL);
    assert_int_equal(nv.st.stance_run, 0);
    assert_true(isnan(nv.st.what_prev[0]));
    near_P(&nv, g_ngp_Phold, 1e-12, 1e-6, "P hold");
    nav_gap_release_tilt(&nv.st.ekf);
    near_P(&nv, g_ngp_Prel, 1e-12, 1e-6, "P release");
    print_message("gap_hold/release_tilt: max |err|/tol %.3f\n", max_err);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_pyramid_paper_h),
        cmocka_unit_test(test_ls_wls_recover_vector),
        cmocka_unit_test(test_fdi_excludes_dead_sensor_after_persist),
        cmocka_unit_test(test_fdi_cache_changes_no_result),
        cmocka_unit_test(test_rows_from_triads_follow_the_row_map),
        cmocka_unit_test(test_calib_apply_and_geometry),
        cmocka_unit_test(test_quaternion_helpers),
        cmocka_unit_test(test_compensated_sum),
        cmocka_unit_test(test_own_trig_accuracy),
        cmocka_unit_test(test_pipeline_still_then_yaw_rotation),
        cmocka_unit_test(test_pipeline_invalid_inertial_sample_holds_state),
        cmocka_unit_test(test_pipeline_gap_holds_state),
        cmocka_unit_test(test_sub_detector_threshold),
        cmocka_unit_test(test_sub_align_accumulate_finish),
        cmocka_unit_test(test_sub_aiding_scheduler),
        cmocka_unit_test(test_sub_propagate_predict),
        cmocka_unit_test(test_sub_gap_hold_release),
    };
    return cmocka_run_group_tests_name("nav", tests, NULL, NULL);
}
