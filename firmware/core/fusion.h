/* fusion.h - array design matrix and weighted least squares per channel (reference/SPEC.md sections 1, 2). */
#ifndef PYRANAV_FUSION_H
#define PYRANAV_FUSION_H

#include <stdint.h>

#include "port.h"

#define FU_MAX_ROWS (3u * PN_MAX_SENSORS)
#define FU_PAPER    0u
#define FU_TRIAD    1u

typedef struct {
    uint8_t n_sensors;        /* sensors 0..n-1 of the geometry */
    uint8_t mode;             /* FU_PAPER (one face-normal row per sensor) or FU_TRIAD (three rows per sensor) */
    uint8_t m;                /* number of rows */
    float h[FU_MAX_ROWS][3];  /* rows of H (body frame) */
    uint8_t sensor[FU_MAX_ROWS];
    uint8_t axis[FU_MAX_ROWS];   /* sensor axis of the row: 0 x, 1 y, 2 z */
    uint16_t rows_of[PN_MAX_SENSORS]; /* row bit mask of each sensor */
    float C[PN_MAX_SENSORS][9];  /* mounting rotation sensor -> body (row-major) */
    float r[PN_MAX_SENSORS][3];  /* lever arm, body frame, m */
} fu_design_t;

/* Build H from mounting rotations C_i (row-major, sensor -> body) and lever arms: paper rows = C_i e_z,
 * triad rows = rows of C_i^T. */
void fu_design_build(fu_design_t *d, int n_sensors, int mode, const float C[][9], const float r[][3]);
/* The pyramid (SPEC 1): sensor i at azimuth az0 + 90 i deg, tilt alpha; radius rho, height h. */
void fu_pyramid(float C[][9], float r[][3], int n, float alpha, float az0, float rho, float h);

/* WLS over the rows in `rows` (bit j = row j) with weights w_j: x = (H^T W H)^-1 H^T W z.
 * Returns 0, or -1 if the rows do not have rank 3 (x set to NaN). */
int fu_wls(const fu_design_t *d, const float *z, const float *w, uint16_t rows, float x[3]);

/* The normal equations of a WLS, N = H^T W H over some rows, with the cofactors of its inverse: they depend on the
 * weights and the rows only, so a caller whose weights stay fixed computes them once (fdi.c caches them). */
typedef struct {
    float n00, n01, n02, n11, n12, n22;  /* N (symmetric) */
    float A, B, Cc, D, E, F, det;        /* cofactors and determinant */
    int n;                               /* rows included */
    uint8_t ok;                          /* rank 3 (the test of fu_wls) */
} fu_normal_t;
/* N over the rows in `rows` with weights w; returns 0, or -1 if they do not have rank 3. */
int fu_normal(const fu_design_t *d, const float *w, uint16_t rows, fu_normal_t *N);
/* x = N^-1 H^T W z over the same rows and weights N was built from; bit for bit fu_wls. Returns 0, or -1 (x NaN)
 * if N is rank deficient. */
int fu_wls_solve(const fu_design_t *d, const fu_normal_t *N, const float *z, const float *w, uint16_t rows, float x[3]);

/* Lever-arm compensation of accel rows (SPEC 2): z_j -= h_j . (dw x r_i + w x (w x r_i)). */
void fu_lever_arm(const fu_design_t *d, float *z_acc, const float w[3], const float dw[3]);

/* Row values of one channel from per-sensor calibrated triads (sensor axes): z_j = s_i[axis_j]. */
void fu_rows_from_triads(const fu_design_t *d, const float s[][3], float *z);

/* Observability guard (reference/SPEC.md 1, "Observability guard"; host: reference.geometry): */
/* 1 if the rows in `rows` (bit j = row j) observe all three axes: det(N) > FU_RANK_TOL (trace(N)/3)^3 with
 * N = H_rows^T H_rows (unit weights), else 0 (fewer than 3 rows included). */
#define FU_RANK_TOL 1e-6f
int fu_observable(const fu_design_t *d, uint16_t rows);
/* 1 if the n sensor indices are all different, else 0. */
int fu_distinct(const uint8_t *idx, int n);
/* Row mask of the sensors whose bit is set in sensor_mask. */
uint16_t fu_rows_of_sensors(const fu_design_t *d, unsigned sensor_mask);

#endif
