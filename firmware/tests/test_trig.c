/* cmocka: the core's float32 trig (pn_trig.c) at the edges of its domain. A NaN or an infinity (a NaN attitude from
 * an unchecked stream_config once reached pn_cosf) and arguments past the reduction's range give NaN, never an
 * undefined float-to-integer conversion (the sanitized build of this suite traps on one). Accuracy over the
 * navigation's ranges is test_nav.c's. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include "pn_math.h"

static void test_non_finite_gives_nan(void **state)
{
    (void)state;
    const float bad[] = {NAN, -NAN, INFINITY, -INFINITY, 3.0e9f * 1.5f, -3.4e38f, 3.4e38f};
    for (unsigned i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        assert_true(isnan(pn_sinf(bad[i])));
        assert_true(isnan(pn_cosf(bad[i])));
    }
    assert_true(isnan(pn_atan2f(INFINITY, 1.0f)) && isnan(pn_atan2f(1.0f, -INFINITY)));
    assert_true(isnan(pn_asinf(NAN)) && isnan(pn_asinf(INFINITY)));
}

static void test_range_edge_still_finite(void **state)
{
    (void)state;
    /* the largest reduced arguments (no phase precision left there, but a defined, finite answer) */
    const float big[] = {3.0e9f, -3.0e9f, 2.9999998e9f, 1.0e8f, -1.0e8f};
    for (unsigned i = 0; i < sizeof big / sizeof big[0]; i++) {
        assert_true(pn_isfinite(pn_sinf(big[i])) && pn_isfinite(pn_cosf(big[i])));
    }
    /* up to 1e7 (4/pi x below 2^24): finite, |sin|, |cos| <= 1, sin^2 + cos^2 = 1 */
    const float x[] = {1.0e7f, -1.0e7f, 9999999.0f, 8192.0f, -8192.5f, 1.0e-30f, 0.0f, -0.0f};
    for (unsigned i = 0; i < sizeof x / sizeof x[0]; i++) {
        float s = pn_sinf(x[i]), c = pn_cosf(x[i]);
        assert_true(pn_isfinite(s) && pn_isfinite(c));
        assert_true(s >= -1.0f && s <= 1.0f && c >= -1.0f && c <= 1.0f);
        assert_true(fabsf(s * s + c * c - 1.0f) < 1e-5f);
    }
    assert_true(pn_sinf(0.0f) == 0.0f && pn_cosf(0.0f) == 1.0f);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_non_finite_gives_nan),
        cmocka_unit_test(test_range_edge_still_finite),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
