/* pn_trig.c - float32 sin, cos, atan2, asin of the core (Cephes single-precision algorithms: Cody-Waite range
 * reduction + minimax polynomials, ~1-2 ulp). The core uses these instead of libm so that the host twin (glibc)
 * and the board (newlib) compute identical bits from identical inputs (with -ffp-contract=off both sides do
 * plain IEEE single operations and sqrtf is correctly rounded on both). */
#include "pn_math.h"

/* Largest |x| reduced: 4/pi * x (3.8e9) stays below 2^32, so the float-to-uint32_t conversion of the octant count is
 * defined. (Cephes loses accuracy above ~8192 already and the result is only finite above 2^24/(4/pi); the
 * navigation's angles are far below either, but the EKF oracle's random injections reach 1e8 rad and more, and a
 * finite answer there is what the old reduction gave.) */
#define TRIG_ARG_MAX 3.0e9f

/* x reduced by multiples of pi/4 (Cephes sinf.c): j octant, y = x - j pi/4 in three parts. NaN for a NaN, an
 * infinity or |x| > TRIG_ARG_MAX: converting such a value to an integer is undefined behaviour in C (a NaN
 * attitude once reached here through an unchecked stream_config), and no float32 phase is left to compute. */
static float reduce(float x, int *oct)
{
    const float FOPI = 1.27323954473516f; /* 4/pi */
    const float DP1 = 0.78515625f, DP2 = 2.4187564849853515625e-4f, DP3 = 3.77489497744594108e-8f;
    float a = x < 0.0f ? -x : x;
    *oct = 0;
    if (!(a <= TRIG_ARG_MAX)) {
        return NAN; /* also false for NaN */
    }
    uint32_t j = (uint32_t)(FOPI * a);
    float y = (float)j;
    if (j & 1u) { /* map zeros to origin */
        j += 1u;
        y += 1.0f;
    }
    *oct = (int)(j & 7u);
    return ((a - y * DP1) - y * DP2) - y * DP3;
}

static float sin_poly(float z, float x) /* sin x on [-pi/4, pi/4], z = x^2 */
{
    return ((-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f) * z * x + x;
}

static float cos_poly(float z) /* cos x on [-pi/4, pi/4], z = x^2 */
{
    return ((2.443315711809948e-5f * z - 1.388731625493765e-3f) * z + 4.166664568298827e-2f) * z * z - 0.5f * z + 1.0f;
}

float pn_sinf(float x)
{
    int j;
    float y = reduce(x, &j), z = y * y;
    int sign = x < 0.0f ? -1 : 1;
    if (j > 3) {
        sign = -sign;
        j -= 4;
    }
    float r = (j == 1 || j == 2) ? cos_poly(z) : sin_poly(z, y);
    return sign < 0 ? -r : r;
}

float pn_cosf(float x)
{
    int j;
    float y = reduce(x, &j), z = y * y;
    int sign = 1;
    if (j > 3) {
        j -= 4;
        sign = -sign;
    }
    if (j > 1) {
        sign = -sign;
    }
    float r = (j == 1 || j == 2) ? sin_poly(z, y) : cos_poly(z);
    return sign < 0 ? -r : r;
}

static float atan_pos(float x) /* atan for x >= 0 (Cephes atanf.c) */
{
    float y = 0.0f;
    if (x > 2.414213562373095f) { /* tan(3 pi/8) */
        y = 0.5f * PN_PI;
        x = -(1.0f / x);
    } else if (x > 0.4142135623730950f) { /* tan(pi/8) */
        y = 0.25f * PN_PI;
        x = (x - 1.0f) / (x + 1.0f);
    }
    float z = x * x;
    return y + (((8.05374449538e-2f * z - 1.38776856032e-1f) * z + 1.99777106478e-1f) * z - 3.33329491539e-1f) * z * x +
           x;
}

float pn_atan2f(float y, float x)
{
    if (!pn_isfinite(x) || !pn_isfinite(y)) {
        return NAN;
    }
    if (x == 0.0f) {
        if (y > 0.0f) {
            return 0.5f * PN_PI;
        }
        if (y < 0.0f) {
            return -0.5f * PN_PI;
        }
        return 0.0f;
    }
    float ay = y < 0.0f ? -y : y, ax = x < 0.0f ? -x : x;
    float a = ay <= ax ? atan_pos(ay / ax) : 0.5f * PN_PI - atan_pos(ax / ay);
    if (x < 0.0f) {
        a = PN_PI - a;
    }
    return y < 0.0f ? -a : a;
}

float pn_asinf(float x)
{
    float a = x < 0.0f ? -x : x, z, r;
    if (!(a <= 1.0f)) {
        return NAN;
    }
    if (a < 1.0e-4f) {
        return x;
    }
    int flag = 0;
    float s = a;
    if (a > 0.5f) {
        z = 0.5f * (1.0f - a);
        s = sqrtf(z);
        flag = 1;
    } else {
        z = a * a;
    }
    r = ((((4.2163199048e-2f * z + 2.4181311049e-2f) * z + 4.5470025998e-2f) * z + 7.4953002686e-2f) * z +
         1.6666752422e-1f) *
            z * s +
        s;
    if (flag) {
        r = 0.5f * PN_PI - (r + r);
    }
    return x < 0.0f ? -r : r;
}
