/* cmocka.h (target) - the subset of the cmocka 1.1 API that the core's suites use, for running those same suites
 * on the Cortex-M4F inside QEMU (semihosting image, see semihost_main.c). It is a small test runner, not a copy of
 * cmocka: assertions record the failure and longjmp out of the test like cmocka does; output follows cmocka's
 * "[ RUN      ] / [       OK ] / [  FAILED  ]" lines on the semihosting console. The host build uses the real
 * libcmocka; this header is found first only by the ARM test build (-I target_test). Unsupported cmocka features
 * (mocks, test_malloc leak checks) are absent on purpose: a suite using them fails to compile for the target. */
#ifndef PN_TARGET_CMOCKA_H
#define PN_TARGET_CMOCKA_H

#include <stddef.h>
#include <stdint.h>

typedef uintmax_t LargestIntegralType;
typedef void (*CMUnitTestFunction)(void **state);
typedef int (*CMFixtureFunction)(void **state);

struct CMUnitTest {
    const char *name;
    CMUnitTestFunction test_func;
    CMFixtureFunction setup_func;
    CMFixtureFunction teardown_func;
    void *initial_state;
};

#define cmocka_unit_test(f)                                  {#f, f, NULL, NULL, NULL}
#define cmocka_unit_test_setup(f, s)                         {#f, f, s, NULL, NULL}
#define cmocka_unit_test_teardown(f, t)                      {#f, f, NULL, t, NULL}
#define cmocka_unit_test_setup_teardown(f, s, t)             {#f, f, s, t, NULL}
#define cmocka_unit_test_prestate(f, p)                      {#f, f, NULL, NULL, p}
#define cmocka_unit_test_prestate_setup_teardown(f, s, t, p) {#f, f, s, t, p}

int pn_cm_run_group(const char *name, const struct CMUnitTest *tests, size_t n, CMFixtureFunction setup,
                    CMFixtureFunction teardown);
#define cmocka_run_group_tests(g, s, t)            pn_cm_run_group(#g, g, sizeof(g) / sizeof((g)[0]), s, t)
#define cmocka_run_group_tests_name(name, g, s, t) pn_cm_run_group(name, g, sizeof(g) / sizeof((g)[0]), s, t)

/* failure reporting; never returns (longjmp to the runner) */
void pn_cm_fail(const char *file, int line, const char *fmt, ...) __attribute__((noreturn, format(printf, 3, 4)));
void pn_cm_skip(const char *file, int line) __attribute__((noreturn));
void print_message(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
void print_error(const char *fmt, ...) __attribute__((format(printf, 1, 2)));
void pn_cm_int_eq(uintmax_t a, uintmax_t b, int want_equal, const char *ea, const char *eb, const char *file, int line);
void pn_cm_range(uintmax_t v, uintmax_t lo, uintmax_t hi, int want_in, const char *ev, const char *file, int line);
void pn_cm_mem_eq(const void *a, const void *b, size_t n, int want_equal, const char *ea, const char *eb,
                  const char *file, int line);
void pn_cm_str_eq(const char *a, const char *b, int want_equal, const char *file, int line);
void pn_cm_float_eq(double a, double b, double eps, int want_equal, const char *file, int line);

#define fail()                     pn_cm_fail(__FILE__, __LINE__, "fail()")
#define fail_msg(...)              pn_cm_fail(__FILE__, __LINE__, __VA_ARGS__)
#define skip()                     pn_cm_skip(__FILE__, __LINE__)
#define assert_true(c)             ((c) ? (void)0 : pn_cm_fail(__FILE__, __LINE__, "%s is false", #c))
#define assert_false(c)            (!(c) ? (void)0 : pn_cm_fail(__FILE__, __LINE__, "%s is true", #c))
#define assert_null(p)             assert_true((p) == NULL)
#define assert_non_null(p)         assert_true((p) != NULL)
#define assert_ptr_equal(a, b)     assert_true((const void *)(a) == (const void *)(b))
#define assert_ptr_not_equal(a, b) assert_true((const void *)(a) != (const void *)(b))
#define assert_int_equal(a, b)     pn_cm_int_eq((uintmax_t)(a), (uintmax_t)(b), 1, #a, #b, __FILE__, __LINE__)
#define assert_int_not_equal(a, b) pn_cm_int_eq((uintmax_t)(a), (uintmax_t)(b), 0, #a, #b, __FILE__, __LINE__)
#define assert_return_code(rc, err)                                                                                    \
    ((int)(rc) >= 0 ? (void)0 : pn_cm_fail(__FILE__, __LINE__, "%s < 0 (%d)", #rc, (int)(rc)))
#define assert_in_range(v, lo, hi)                                                                                     \
    pn_cm_range((uintmax_t)(v), (uintmax_t)(lo), (uintmax_t)(hi), 1, #v, __FILE__, __LINE__)
#define assert_not_in_range(v, lo, hi)                                                                                 \
    pn_cm_range((uintmax_t)(v), (uintmax_t)(lo), (uintmax_t)(hi), 0, #v, __FILE__, __LINE__)
#define assert_memory_equal(a, b, n)     pn_cm_mem_eq((a), (b), (n), 1, #a, #b, __FILE__, __LINE__)
#define assert_memory_not_equal(a, b, n) pn_cm_mem_eq((a), (b), (n), 0, #a, #b, __FILE__, __LINE__)
#define assert_string_equal(a, b)        pn_cm_str_eq((a), (b), 1, __FILE__, __LINE__)
#define assert_string_not_equal(a, b)    pn_cm_str_eq((a), (b), 0, __FILE__, __LINE__)
#define assert_float_equal(a, b, e)      pn_cm_float_eq((double)(a), (double)(b), (double)(e), 1, __FILE__, __LINE__)
#define assert_float_not_equal(a, b, e)  pn_cm_float_eq((double)(a), (double)(b), (double)(e), 0, __FILE__, __LINE__)
#define assert_double_equal(a, b, e)     assert_float_equal(a, b, e)

#endif /* PN_TARGET_CMOCKA_H */
