/* cmocka: the observability guard (reference/SPEC.md 1, "Observability guard") in the core: the rank test of the
 * design matrix per set of rows, and distinct sensor indices. The same rule as reference.geometry on the host. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include <cmocka.h>

#include "fusion.h"
#include "pn_math.h"

static void pyramid_design(fu_design_t *d, int n, int mode, float alpha_deg)
{
    float C[4][9], r[4][3];
    const float deg = PN_PI / 180.0f;
    fu_pyramid(C, r, n, alpha_deg * deg, 45.0f * deg, 0.012f, 0.0f);
    fu_design_build(d, n, mode, (const float (*)[9])C, (const float (*)[3])r);
}

static uint16_t all_rows(const fu_design_t *d) { return (uint16_t)((1u << d->m) - 1u); }

static void test_paper_needs_three_faces(void **state)
{
    (void)state;
    fu_design_t d;
    for (int n = 1; n <= 4; n++) {
        pyramid_design(&d, n, FU_PAPER, 35.26439f);
        assert_int_equal(d.m, n);
        assert_int_equal(fu_observable(&d, all_rows(&d)), n >= 3); /* one face normal per sensor */
    }
    /* any three of the four faces, and not two */
    pyramid_design(&d, 4, FU_PAPER, 35.26439f);
    for (unsigned mask = 0; mask < 16u; mask++) {
        int bits = (int)((mask & 1u) + ((mask >> 1) & 1u) + ((mask >> 2) & 1u) + ((mask >> 3) & 1u));
        assert_int_equal(fu_observable(&d, fu_rows_of_sensors(&d, mask)), bits >= 3);
    }
}

static void test_triad_one_sensor_is_enough(void **state)
{
    (void)state;
    fu_design_t d;
    pyramid_design(&d, 1, FU_TRIAD, 35.26439f);
    assert_int_equal(d.m, 3);
    assert_int_equal(fu_observable(&d, all_rows(&d)), 1);
    assert_int_equal(fu_observable(&d, 0x3u), 0); /* two axes of one sensor */
    pyramid_design(&d, 4, FU_TRIAD, 35.26439f);
    assert_int_equal(fu_observable(&d, all_rows(&d)), 1);
    /* the face normals of two sensors plus one more axis: rank 3 */
    uint16_t rows = (uint16_t)((1u << 2) | (1u << 5) | (1u << 0));
    assert_int_equal(fu_observable(&d, rows), 1);
}

static void test_tilt_limit(void **state)
{
    (void)state;
    /* paper mode, four faces: det(N) / (tr N / 3)^3 = 6.75 cos^4(a) sin^2(a); FU_RANK_TOL 1e-6 is crossed near
     * a = 88.9 deg (geom_alpha_deg allows 1..89) */
    fu_design_t d;
    pyramid_design(&d, 4, FU_PAPER, 85.0f);
    assert_int_equal(fu_observable(&d, all_rows(&d)), 1);
    pyramid_design(&d, 4, FU_PAPER, 89.0f);
    assert_int_equal(fu_observable(&d, all_rows(&d)), 0);
    pyramid_design(&d, 4, FU_PAPER, 1.0f); /* flat faces: z barely observed; 6.75 cos^4 sin^2 = 2.0e-3 */
    assert_int_equal(fu_observable(&d, all_rows(&d)), 1);
}

static void test_duplicates(void **state)
{
    (void)state;
    const uint8_t ok[4] = {0, 1, 2, 3}, dup[4] = {0, 0, 1, 2}, late[4] = {3, 1, 2, 1};
    assert_int_equal(fu_distinct(ok, 4), 1);
    assert_int_equal(fu_distinct(dup, 4), 0);
    assert_int_equal(fu_distinct(dup, 1), 1); /* only the first n count */
    assert_int_equal(fu_distinct(late, 3), 1);
    assert_int_equal(fu_distinct(late, 4), 0);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_paper_needs_three_faces),
        cmocka_unit_test(test_triad_one_sensor_is_enough),
        cmocka_unit_test(test_tilt_limit),
        cmocka_unit_test(test_duplicates),
    };
    return cmocka_run_group_tests_name("geometry guard", tests, NULL, NULL);
}
