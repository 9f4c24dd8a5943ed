/* cmocka: the C navigation blocks against golden values from the reference pipeline (golden/fixtures.h, generated
 * by golden/gen.py from reference/ (fusion, ins, detectors, ekf) with float32-representable inputs).
 *
 * Tolerances (float32 C vs float64 Python on the same inputs; documented in docs/firmware.md):
 *   fusion x: 1e-4 (1 + |x|); parity T: 2e-3 + 1e-4 T; decisions (detected, isolated, rows): exact
 *   lever arm: 1e-4 m/s^2;  INS step: q 2e-6, v 1e-5 m/s, p 1e-5 m (+ 2e-7 |p|), f_n 2e-5 m/s^2
 *   alignment: q 2e-6, gyro bias 1e-9 rad/s, field norm 1e-4 relative, dip 1e-5 rad
 *   detector T: 1e-4 relative
 *   EKF predict / updates: P 1e-4 relative to max |P| of the matrix; states 1e-6 (p: 1e-5 m); NIS 1e-3 relative */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include <cmocka.h>

#include "detector.h"
#include "ekf.h"
#include "fdi.h"
#include "fusion.h"
#include "golden/fixtures.h"
#include "ins.h"

static void near(double got, double want, double tol, const char *what, int i)
{
    if (isnan(want) && isnan(got)) {
        return;
    }
    if (!(fabs(got - want) <= tol)) {
        print_error("%s[%d]: got %.9g want %.9g (|diff| %.3g > tol %.3g)\n", what, i, got, want, fabs(got - want), tol);
        fail();
    }
}

static void design(fu_design_t *d, int mode)
{
    float C[4][9], r[4][3];
    const float deg = PN_PI / 180.0f;
    fu_pyramid(C, r, 4, 35.26439f * deg, 45.0f * deg, 0.012f, 0.0f);
    fu_design_build(d, 4, mode, (const float (*)[9])C, (const float (*)[3])r);
}

static void test_fusion_fdi(void **state)
{
    (void)state;
    for (int k = 0; k < G_FU_N; k++) {
        fu_design_t d;
        design(&d, g_fu_mode[k]);
        fdi_cfg_t c = {.enable = 1, .persist = 5, .zq = 4.75f, .rel = 0.02f};
        fdi_state_t s;
        fdi_reset(&s);
        fdi_out_t o;
        fdi_channel_step(&s, &c, &d, &g_fu_z[12 * k], &g_fu_sig2[12 * k], &o);
        assert_int_equal(o.detected, g_fu_det[k]);
        assert_int_equal(o.isolated, g_fu_iso[k]);
        assert_int_equal(o.rows, g_fu_rows[k]);
        for (int i = 0; i < 3; i++) {
            near(o.x[i], g_fu_x[3 * k + i], 1e-4 * (1.0 + fabs(g_fu_x[3 * k + i])), "fu_x", k);
        }
        near(o.T, g_fu_T[k], 2e-3 + 1e-4 * fabs(g_fu_T[k]), "fu_T", k);
    }
}

static void test_lever_arm(void **state)
{
    (void)state;
    fu_design_t d;
    design(&d, FU_TRIAD);
    float z[12];
    for (int j = 0; j < 12; j++) {
        z[j] = g_la_z[j];
    }
    fu_lever_arm(&d, z, g_la_w, g_la_dw);
    for (int j = 0; j < 12; j++) {
        near(z[j], g_la_out[j], 1e-4, "lever", j);
    }
}

static void test_ins_step(void **state)
{
    (void)state;
    for (int k = 0; k < G_INS_N; k++) {
        ins_state_t s;
        for (int i = 0; i < 4; i++) {
            s.q[i] = g_ins_q0[4 * k + i];
        }
        for (int i = 0; i < 3; i++) {
            s.v[i] = g_ins_v0[3 * k + i];
            ksum_set(&s.p[i], g_ins_p0[3 * k + i]);
        }
        ins_step(&s, &g_ins_w[3 * k], &g_ins_f[3 * k], 0.001f, 9.81f, &g_ins_wp[3 * k],
                 k % 2); /* gen.py: odd = order 1 */
        float p[3];
        ins_pos(&s, p);
        for (int i = 0; i < 4; i++) {
            near(s.q[i], g_ins_q[4 * k + i], 2e-6, "ins_q", k);
        }
        for (int i = 0; i < 3; i++) {
            near(s.v[i], g_ins_v[3 * k + i], 1e-5, "ins_v", k);
            near(p[i], g_ins_p[3 * k + i], 1e-5 + 2e-7 * fabs(g_ins_p[3 * k + i]), "ins_p", k);
            near(s.f_n[i], g_ins_fn[3 * k + i], 2e-5, "ins_fn", k);
        }
    }
}

static void test_align(void **state)
{
    (void)state;
    ins_state_t s;
    float bg[3], norm, dip;
    ins_align(&s, &g_al_in[0], &g_al_in[3], &g_al_in[6], 1, 1, bg, &norm, &dip);
    for (int i = 0; i < 4; i++) {
        near(s.q[i], g_al_q[i], 2e-6, "align_q", i);
    }
    for (int i = 0; i < 3; i++) {
        near(bg[i], g_al_bg[i], 1e-9, "align_bg", i);
    }
    near(norm, g_al_ref[0], 1e-4 * g_al_ref[0], "align_norm", 0);
    near(dip, g_al_ref[1], 1e-5, "align_dip", 0);
}

static void test_detectors(void **state)
{
    (void)state;
    const det_type_t types[4] = {DET_GLRT, DET_MV, DET_MAG, DET_ARE}; /* gen.py order */
    for (int t = 0; t < 4; t++) {
        det_cfg_t c = {.type = (uint8_t)types[t],
                       .window = G_DET_W,
                       .sigma_a = 0.01f,
                       .sigma_w = 0.0017453292f,
                       .gamma = 3e4f,
                       .g = 9.81f};
        det_state_t s;
        det_reset(&s);
        for (int k = 0; k < G_DET_K; k++) {
            float T = det_step(&s, &c, &g_det_f[3 * k], &g_det_w[3 * k]);
            double want = g_det_T[G_DET_K * t + k];
            if (k < G_DET_W - 1) {
                assert_true(isnan(T) && isnan(want)); /* window not full yet */
                assert_int_equal(det_decide(&c, T), 1);
            } else {
                near(T, want, 1e-4 * fabs(want), "det_T", G_DET_K * t + k);
            }
        }
    }
}

static double max_abs(const double *a, int n)
{
    double m = 0;
    for (int i = 0; i < n; i++) {
        if (fabs(a[i]) > m) {
            m = fabs(a[i]);
        }
    }
    return m;
}

static void test_ekf_predict(void **state)
{
    (void)state;
    ekf_t e;
    for (int r = 0; r < EKF_NX; r++) {
        e.qdiag[r] = g_ekf_qd[r];
        for (int c = 0; c < EKF_NX; c++) {
            e.P[r][c] = g_ekf_P0[EKF_NX * r + c];
        }
    }
    float R[9];
    q_to_r(R, g_ekf_q);
    ekf_predict(&e, R, g_ekf_fn, 0.001f);
    double tol = 1e-4 * max_abs(g_ekf_Ppred, EKF_NX * EKF_NX);
    for (int r = 0; r < EKF_NX; r++) {
        for (int c = 0; c < EKF_NX; c++) {
            near(e.P[r][c], g_ekf_Ppred[EKF_NX * r + c], tol, "P_pred", EKF_NX * r + c);
        }
    }
}

typedef struct {
    const char *name;
    int i0, m, lock;
    float rvar;
    const float *y;
    const double *P, *q, *v, *p, *bg, *ba, *nis;
} upd_case_t;

static void test_ekf_updates(void **state)
{
    (void)state;
    const upd_case_t cases[3] = {
        {"zupt", G_UPD_ZUPT_I0, G_UPD_ZUPT_M, G_UPD_ZUPT_LOCK, g_upd_zupt_rvar, g_upd_zupt_y, g_upd_zupt_P,
         g_upd_zupt_q, g_upd_zupt_v, g_upd_zupt_p, g_upd_zupt_bg, g_upd_zupt_ba, g_upd_zupt_nis},
        {"aru", G_UPD_ARU_I0, G_UPD_ARU_M, G_UPD_ARU_LOCK, g_upd_aru_rvar, g_upd_aru_y, g_upd_aru_P, g_upd_aru_q,
         g_upd_aru_v, g_upd_aru_p, g_upd_aru_bg, g_upd_aru_ba, g_upd_aru_nis},
        {"mag", G_UPD_MAG_I0, G_UPD_MAG_M, G_UPD_MAG_LOCK, g_upd_mag_rvar, g_upd_mag_y, g_upd_mag_P, g_upd_mag_q,
         g_upd_mag_v, g_upd_mag_p, g_upd_mag_bg, g_upd_mag_ba, g_upd_mag_nis},
    };
    for (int k = 0; k < 3; k++) {
        const upd_case_t *u = &cases[k];
        ekf_t e;
        for (int r = 0; r < EKF_NX; r++) {
            for (int c = 0; c < EKF_NX; c++) {
                e.P[r][c] = g_upd_P[EKF_NX * r + c];
            }
        }
        ins_state_t s;
        float bg[3], ba[3];
        for (int i = 0; i < 4; i++) {
            s.q[i] = g_ekf_q[i];
        }
        for (int i = 0; i < 3; i++) {
            s.v[i] = g_upd_v[i];
            ksum_set(&s.p[i], g_upd_p[i]);
            bg[i] = g_upd_bg[i];
            ba[i] = g_upd_ba[i];
        }
        ekf_nominal_t nom = {&s, bg, ba};
        float R[9];
        q_to_r(R, g_ekf_q);
        float nis = ekf_update_block(&e, u->i0, u->m, u->rvar, u->y, &nom, u->lock, R);
        double tol = 1e-4 * max_abs(u->P, EKF_NX * EKF_NX);
        for (int r = 0; r < EKF_NX; r++) {
            for (int c = 0; c < EKF_NX; c++) {
                near(e.P[r][c], u->P[EKF_NX * r + c], tol, u->name, EKF_NX * r + c);
            }
        }
        float p[3];
        ins_pos(&s, p);
        for (int i = 0; i < 4; i++) {
            near(s.q[i], u->q[i], 1e-6, "upd_q", k);
        }
        for (int i = 0; i < 3; i++) {
            near(s.v[i], u->v[i], 1e-6, "upd_v", k);
            near(p[i], u->p[i], 1e-5, "upd_p", k);
            near(bg[i], u->bg[i], 1e-6, "upd_bg", k);
            near(ba[i], u->ba[i], 1e-6, "upd_ba", k);
        }
        near(nis, u->nis[0], 1e-3 * fabs(u->nis[0]), "nis", k);
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_fusion_fdi),  cmocka_unit_test(test_lever_arm), cmocka_unit_test(test_ins_step),
        cmocka_unit_test(test_align),       cmocka_unit_test(test_detectors), cmocka_unit_test(test_ekf_predict),
        cmocka_unit_test(test_ekf_updates),
    };
    return cmocka_run_group_tests_name("golden", tests, NULL, NULL);
}
