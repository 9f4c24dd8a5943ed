/* pn_math.h - float32 vector, matrix and quaternion helpers for the core (header-only, static inline).
 * Conventions (reference/SPEC.md section 0): column 3-vectors, row-major 3x3, quaternions Hamilton [w, x, y, z],
 * q_nb rotates body -> nav. The only libm call is sqrtf (IEEE, identical everywhere); sin/cos/atan2/asin are the
 * core's own (pn_trig.c), so the twin and the board produce the same bits. */
#ifndef PYRANAV_PN_MATH_H
#define PYRANAV_PN_MATH_H

#include <math.h>
#include <stdint.h>

#define PN_PI 3.14159265358979323846f

/* pn_trig.c */
float pn_sinf(float x);
float pn_cosf(float x);
float pn_atan2f(float y, float x);
float pn_asinf(float x);

static inline void v3_set(float o[3], float x, float y, float z)
{
    o[0] = x;
    o[1] = y;
    o[2] = z;
}
static inline void v3_copy(float o[3], const float a[3])
{
    o[0] = a[0];
    o[1] = a[1];
    o[2] = a[2];
}
static inline void v3_add(float o[3], const float a[3], const float b[3])
{
    o[0] = a[0] + b[0];
    o[1] = a[1] + b[1];
    o[2] = a[2] + b[2];
}
static inline void v3_sub(float o[3], const float a[3], const float b[3])
{
    o[0] = a[0] - b[0];
    o[1] = a[1] - b[1];
    o[2] = a[2] - b[2];
}
static inline void v3_scale(float o[3], const float a[3], float s)
{
    o[0] = a[0] * s;
    o[1] = a[1] * s;
    o[2] = a[2] * s;
}
static inline float v3_dot(const float a[3], const float b[3]) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
static inline float v3_norm(const float a[3]) { return sqrtf(v3_dot(a, a)); }
static inline void v3_cross(float o[3], const float a[3], const float b[3])
{
    float x = a[1] * b[2] - a[2] * b[1];
    float y = a[2] * b[0] - a[0] * b[2];
    float z = a[0] * b[1] - a[1] * b[0];
    o[0] = x;
    o[1] = y;
    o[2] = z;
}
/* o = M a (M row-major 3x3) */
static inline void m3_mul_v(float o[3], const float m[9], const float a[3])
{
    float x = m[0] * a[0] + m[1] * a[1] + m[2] * a[2];
    float y = m[3] * a[0] + m[4] * a[1] + m[5] * a[2];
    float z = m[6] * a[0] + m[7] * a[1] + m[8] * a[2];
    o[0] = x;
    o[1] = y;
    o[2] = z;
}
/* o = M^T a */
static inline void m3t_mul_v(float o[3], const float m[9], const float a[3])
{
    float x = m[0] * a[0] + m[3] * a[1] + m[6] * a[2];
    float y = m[1] * a[0] + m[4] * a[1] + m[7] * a[2];
    float z = m[2] * a[0] + m[5] * a[1] + m[8] * a[2];
    o[0] = x;
    o[1] = y;
    o[2] = z;
}
/* o = A B (3x3, o may not alias) */
static inline void m3_mul(float o[9], const float a[9], const float b[9])
{
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) {
            o[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
        }
    }
}

/* Hamilton product o = p (x) q (o may alias) */
static inline void q_mul(float o[4], const float p[4], const float q[4])
{
    float w = p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3];
    float x = p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2];
    float y = p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1];
    float z = p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0];
    o[0] = w;
    o[1] = x;
    o[2] = y;
    o[3] = z;
}
static inline void q_normalize(float q[4])
{
    float n = sqrtf(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    float s = 1.0f / n;
    q[0] *= s;
    q[1] *= s;
    q[2] *= s;
    q[3] *= s;
}
/* Quaternion exponential of a rotation vector (SPEC 0), normalised. For the small angles of one sample step a
 * Taylor series is used (cheaper than the general pn_sinf/pn_cosf). */
static inline void q_exp(float o[4], const float phi[3])
{
    float t2 = v3_dot(phi, phi);
    float theta = sqrtf(t2);
    float c, s; /* cos(theta/2), sin(theta/2)/theta */
    if (theta < 1e-8f) {
        c = 1.0f;
        s = 0.5f;
    } else if (theta < 0.25f) {
        /* h = theta/2; cos h = 1 - h^2/2 + h^4/24 - h^6/720; sin(h)/theta = 1/2 (1 - h^2/6 + h^4/120 - h^6/5040) */
        float h2 = 0.25f * t2;
        c = 1.0f - h2 * (0.5f - h2 * (1.0f / 24.0f - h2 * (1.0f / 720.0f)));
        s = 0.5f * (1.0f - h2 * (1.0f / 6.0f - h2 * (1.0f / 120.0f - h2 * (1.0f / 5040.0f))));
    } else {
        c = pn_cosf(0.5f * theta);
        s = pn_sinf(0.5f * theta) / theta;
    }
    o[0] = c;
    o[1] = s * phi[0];
    o[2] = s * phi[1];
    o[3] = s * phi[2];
    q_normalize(o);
}
/* Rotation matrix R(q) (row-major), SPEC 0 */
static inline void q_to_r(float r[9], const float q[4])
{
    float w = q[0], x = q[1], y = q[2], z = q[3];
    r[0] = 1.0f - 2.0f * (y * y + z * z);
    r[1] = 2.0f * (x * y - w * z);
    r[2] = 2.0f * (x * z + w * y);
    r[3] = 2.0f * (x * y + w * z);
    r[4] = 1.0f - 2.0f * (x * x + z * z);
    r[5] = 2.0f * (y * z - w * x);
    r[6] = 2.0f * (x * z - w * y);
    r[7] = 2.0f * (y * z + w * x);
    r[8] = 1.0f - 2.0f * (x * x + y * y);
}
/* Quaternion of R = Rz(yaw) Ry(pitch) Rx(roll) */
static inline void q_from_euler(float q[4], float roll, float pitch, float yaw)
{
    float cr = pn_cosf(0.5f * roll), sr = pn_sinf(0.5f * roll);
    float cp = pn_cosf(0.5f * pitch), sp = pn_sinf(0.5f * pitch);
    float cy = pn_cosf(0.5f * yaw), sy = pn_sinf(0.5f * yaw);
    q[0] = cy * cp * cr + sy * sp * sr;
    q[1] = cy * cp * sr - sy * sp * cr;
    q[2] = cy * sp * cr + sy * cp * sr;
    q[3] = sy * cp * cr - cy * sp * sr;
}
/* Rotation matrix of a [w,x,y,z] quaternion that need not be exactly unit (calibration q_sb): normalise first. */
static inline void q_to_r_unit(float r[9], const float qin[4])
{
    float q[4] = {qin[0], qin[1], qin[2], qin[3]};
    q_normalize(q);
    q_to_r(r, q);
}

/* Compensated (Neumaier/TwoSum) accumulator: value = hi + lo, for long float32 sums such as position. */
typedef struct {
    float hi, lo;
} pn_ksum_t;

static inline void ksum_add(pn_ksum_t *s, float x)
{
    float t = s->hi + x;
    /* TwoSum without branches: exact rounding error of hi + x (needs no FMA contraction: -ffp-contract=off) */
    float bp = t - s->hi;
    float err = (s->hi - (t - bp)) + (x - bp);
    s->hi = t;
    s->lo += err;
}
static inline float ksum_value(const pn_ksum_t *s) { return s->hi + s->lo; }
static inline void ksum_set(pn_ksum_t *s, float x)
{
    s->hi = x;
    s->lo = 0.0f;
}

static inline int pn_isfinite(float x) { return (x - x) == 0.0f; } /* NaN and inf fail; no libm needed */

#endif
