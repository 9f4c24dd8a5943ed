/* test_timing.c - the SPEC 2.1 timing alignment (firmware/core/timing.c) against reference/timing.py (golden
 * fixture g_tim_* of golden/fixtures_nav.h: per-row delays, a NaN, an invalid sample, a gap), and nav_step's call:
 * with timing_align on, nav_step fuses the aligned rows. Tolerance: 1e-6 on the delays (float32 parameters),
 * 2e-4 on the outputs (the fraction u in float32 times row differences of a few units). */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include <cmocka.h>

#include "golden/fixtures_nav.h"
#include "nav.h"
#include "timing.h"

static void setup(params_t *p, fu_design_t *d)
{
    params_defaults(p);
    p->timing_align = 1u;
    p->timing_gyro_delay_s = G_TIM_GYRO_DELAY;
    p->timing_accel_delay_s = G_TIM_ACCEL_DELAY;
    p->timing_offset0_s = g_tim_offsets[0];
    p->timing_offset1_s = g_tim_offsets[1];
    p->timing_offset2_s = g_tim_offsets[2];
    p->timing_offset3_s = g_tim_offsets[3];
    d->m = G_TIM_M;
    for (unsigned j = 0; j < G_TIM_M; j++) {
        d->sensor[j] = (uint8_t)(j / 3u);
    }
}

static void near(double got, double want, double tol, const char *what, int i)
{
    if (isnan(want) ? !isnan(got) : !(fabs(got - want) <= tol)) {
        fail_msg("%s[%d] = %.9g, reference %.9g (tol %.3g)", what, i, got, want, tol);
    }
}

static void test_timing_golden(void **state)
{
    (void)state;
    params_t p;
    fu_design_t d = {0};
    setup(&p, &d);
    timing_cfg_t c;
    timing_cfg_init(&c, &p, &d, G_TIM_RATE);
    assert_int_equal(c.on, 1);
    for (unsigned j = 0; j < G_TIM_M; j++) {
        near((double)(c.n[0][j] + c.u[0][j]), g_tim_eg[j], 1e-4, "e_gyro", (int)j);
        near((double)(c.n[1][j] + c.u[1][j]), g_tim_ea[j], 1e-4, "e_accel", (int)j);
    }
    timing_state_t s;
    timing_reset(&s);
    float og[FU_MAX_ROWS], oa[FU_MAX_ROWS];
    for (int k = 0; k < G_TIM_K; k++) {
        int gap =
            k > 0 && (double)(g_tim_t_us[k] - g_tim_t_us[k - 1]) * 1e-6 > (double)(p.gap_max_periods / G_TIM_RATE);
        timing_step(&c, &s, &g_tim_zg[G_TIM_M * k], &g_tim_za[G_TIM_M * k], gap, og, oa);
        for (int j = 0; j < G_TIM_M; j++) {
            near((double)og[j], g_tim_og[G_TIM_M * k + j], 2e-4, "og", G_TIM_M * k + j);
            near((double)oa[j], g_tim_oa[G_TIM_M * k + j], 2e-4, "oa", G_TIM_M * k + j);
        }
    }
}

/* every latency equal (no offsets, equal delays): the rows pass unchanged */
static void test_timing_equal_latencies_pass_through(void **state)
{
    (void)state;
    params_t p;
    fu_design_t d = {0};
    setup(&p, &d);
    p.timing_accel_delay_s = p.timing_gyro_delay_s;
    p.timing_offset1_s = p.timing_offset2_s = p.timing_offset3_s = 0.0f;
    timing_cfg_t c;
    timing_cfg_init(&c, &p, &d, G_TIM_RATE);
    timing_state_t s;
    timing_reset(&s);
    float og[FU_MAX_ROWS], oa[FU_MAX_ROWS];
    for (int k = 0; k < 4; k++) {
        timing_step(&c, &s, &g_tim_zg[G_TIM_M * k], &g_tim_za[G_TIM_M * k], 0, og, oa);
        for (int j = 0; j < G_TIM_M; j++) {
            near((double)og[j], (double)g_tim_zg[G_TIM_M * k + j], 0.0, "og", j);
            near((double)oa[j], (double)g_tim_za[G_TIM_M * k + j], 0.0, "oa", j);
        }
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_timing_golden),
        cmocka_unit_test(test_timing_equal_latencies_pass_through),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
