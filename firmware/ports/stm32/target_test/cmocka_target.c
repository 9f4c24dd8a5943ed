/* cmocka_target.c - the on-target runner behind target_test/cmocka.h. */
#include <setjmp.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "cmocka.h"

typedef struct {
    jmp_buf env;
    int in_test;
    int skipped;
} pn_cm_ctx_t;

/* The one piece of runner state: assertions are macros without a context argument (cmocka's API), so the jump
 * target must be reachable from them. Test image only, never part of a firmware image. */
static pn_cm_ctx_t pn_cm;

static void vmsg(const char *fmt, va_list ap) { vprintf(fmt, ap); }

void print_message(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vmsg(fmt, ap);
    va_end(ap);
}

void print_error(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vmsg(fmt, ap);
    va_end(ap);
}

void pn_cm_fail(const char *file, int line, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    printf("[  ERROR   ] --- ");
    vprintf(fmt, ap);
    va_end(ap);
    printf("\n[   LINE   ] --- %s:%d: error: Failure!\n", file, line);
    if (pn_cm.in_test) {
        longjmp(pn_cm.env, 1);
    }
    for (;;) {
    }
}

void pn_cm_skip(const char *file, int line)
{
    (void)file;
    (void)line;
    pn_cm.skipped = 1;
    longjmp(pn_cm.env, 1);
}

void pn_cm_int_eq(uintmax_t a, uintmax_t b, int want_equal, const char *ea, const char *eb, const char *file, int line)
{
    if ((a == b) != (want_equal != 0)) {
        pn_cm_fail(file, line, "%s (%#llx) %s %s (%#llx)", ea, (unsigned long long)a, want_equal ? "!=" : "==", eb,
                   (unsigned long long)b);
    }
}

void pn_cm_range(uintmax_t v, uintmax_t lo, uintmax_t hi, int want_in, const char *ev, const char *file, int line)
{
    int in = v >= lo && v <= hi;
    if (in != (want_in != 0)) {
        pn_cm_fail(file, line, "%s = %llu is %s range [%llu, %llu]", ev, (unsigned long long)v,
                   want_in ? "not in" : "in", (unsigned long long)lo, (unsigned long long)hi);
    }
}

void pn_cm_mem_eq(const void *a, const void *b, size_t n, int want_equal, const char *ea, const char *eb,
                  const char *file, int line)
{
    int eq = memcmp(a, b, n) == 0;
    if (eq != (want_equal != 0)) {
        size_t i = 0u;
        const uint8_t *pa = a, *pb = b;
        while (i < n && pa[i] == pb[i]) {
            i++;
        }
        pn_cm_fail(file, line, "%s and %s (%u bytes) %s (first difference at %u)", ea, eb, (unsigned)n,
                   want_equal ? "differ" : "are equal", (unsigned)i);
    }
}

void pn_cm_str_eq(const char *a, const char *b, int want_equal, const char *file, int line)
{
    if ((strcmp(a, b) == 0) != (want_equal != 0)) {
        pn_cm_fail(file, line, "\"%s\" %s \"%s\"", a, want_equal ? "!=" : "==", b);
    }
}

void pn_cm_float_eq(double a, double b, double eps, int want_equal, const char *file, int line)
{
    double d = a > b ? a - b : b - a;
    if ((d <= eps) != (want_equal != 0)) {
        pn_cm_fail(file, line, "%.9g %s %.9g (epsilon %.3g)", a, want_equal ? "!=" : "==", b, eps);
    }
}

/* One test with its fixtures; setjmp lives here so no caller variable can be clobbered by the longjmp. */
static int run_one(const struct CMUnitTest *t, void **state)
{
    int ok = 0;
    pn_cm.skipped = 0;
    pn_cm.in_test = 1;
    if (setjmp(pn_cm.env) == 0) {
        if (t->setup_func && t->setup_func(state) != 0) {
            printf("[  ERROR   ] setup of %s failed\n", t->name);
        } else {
            t->test_func(state);
            ok = 1;
        }
    }
    pn_cm.in_test = 0;
    return ok;
}

int pn_cm_run_group(const char *name, const struct CMUnitTest *tests, size_t n, CMFixtureFunction setup,
                    CMFixtureFunction teardown)
{
    void *group_state = NULL;
    int failed = 0, passed = 0;
    printf("[==========] Running %u test(s) of %s.\n", (unsigned)n, name);
    if (setup && setup(&group_state) != 0) {
        printf("[  ERROR   ] group setup of %s failed\n", name);
        return (int)n;
    }
    for (size_t i = 0u; i < n; ++i) {
        const struct CMUnitTest *t = &tests[i];
        void *state = t->initial_state ? t->initial_state : group_state;
        printf("[ RUN      ] %s\n", t->name);
        int ok = run_one(t, &state);
        if (t->teardown_func) {
            (void)t->teardown_func(&state);
        }
        if (pn_cm.skipped) {
            /* the project forbids skipped checks: a skip on target counts as a failure */
            printf("[  FAILED  ] %s (skipped)\n", t->name);
            failed++;
        } else if (ok) {
            printf("[       OK ] %s\n", t->name);
            passed++;
        } else {
            printf("[  FAILED  ] %s\n", t->name);
            failed++;
        }
    }
    if (teardown) {
        (void)teardown(&group_state);
    }
    printf("[==========] %s: %u test(s) run.\n[  PASSED  ] %d test(s).\n", name, (unsigned)n, passed);
    if (failed) {
        printf("[  FAILED  ] %d test(s).\n", failed);
    }
    return failed;
}
