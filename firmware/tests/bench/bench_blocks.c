/* bench_blocks - cost of the core's navigation blocks per four-sensor sample on the host.
 *   bench_blocks [--n N] [--reps R] [--block NAME]     NAME: fusion ins detector ekf_predict ekf_update pipeline (default all)
 * Prints one JSON object: {"n": N, "ns_per_call": {block: ns, ...}}. Inputs are a synthetic but realistic swing
 * sample (four sensors, triad rows, default parameters). Under valgrind --tool=callgrind run it with
 * --collect-atstart=no --toggle-collect=bench_run_<block> so only that block's instructions are counted
 * (bench/twin_cli.py does this). Each bench_run_* is noinline and loops the block N times. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "detector.h"
#include "ekf.h"
#include "fdi.h"
#include "nav.h"
#include "params_gen.h"

typedef struct {
    params_t p;
    fu_design_t d;
    float z[3][FU_MAX_ROWS], sig2[3][FU_MAX_ROWS];
    float z_alt[3][FU_MAX_ROWS]; /* z with a small change per row: consecutive samples differ, as they do on a walk */
    fdi_cfg_t fc;
    fdi_state_t fs[3];
    det_cfg_t dc;
    det_state_t ds;
    ekf_t e;
    ekf_cfg_t ec;
    ins_state_t ins;
    float bg[3], ba[3], R[9];
    nav_t nav;
    volatile float sink;
} bench_t;

static bench_t B;

static void setup(void)
{
    params_defaults(&B.p);
    float C[4][9], r[4][3];
    const float deg = PN_PI / 180.0f;
    fu_pyramid(C, r, 4, B.p.geom_alpha_deg * deg, B.p.geom_azimuth0_deg * deg, B.p.geom_radius_m, 0.0f);
    fu_design_build(&B.d, 4, FU_TRIAD, (const float (*)[9])C, (const float (*)[3])r);
    const float w[3] = {0.3f, 4.0f, -0.2f}, f[3] = {2.0f, -1.0f, 12.0f}, m[3] = {20.0f, 10.0f, -40.0f};
    for (unsigned j = 0; j < B.d.m; j++) {
        B.z[0][j] = v3_dot(B.d.h[j], w) + 0.001f * (float)j;
        B.z[1][j] = v3_dot(B.d.h[j], f) + 0.01f * (float)j;
        B.z[2][j] = v3_dot(B.d.h[j], m) + 0.1f * (float)j;
        for (int c = 0; c < 3; c++) {
            B.z_alt[c][j] = B.z[c][j] + 1e-4f * (float)(j % 3u + 1u);
        }
        B.sig2[0][j] = B.p.fusion_sigma_gyro * B.p.fusion_sigma_gyro;
        B.sig2[1][j] = B.p.fusion_sigma_acc * B.p.fusion_sigma_acc;
        B.sig2[2][j] = B.p.fusion_sigma_mag * B.p.fusion_sigma_mag;
    }
    B.fc = (fdi_cfg_t){.enable = 1, .persist = 50, .zq = B.p.fdi_threshold, .rel = B.p.fdi_rel_acc};
    B.dc = (det_cfg_t){.type = 0,
                       .window = (uint8_t)B.p.detector_window,
                       .sigma_a = B.p.detector_sigma_a,
                       .sigma_w = B.p.detector_sigma_g,
                       .gamma = B.p.detector_gamma,
                       .g = B.p.gravity};
    det_reset(&B.ds);
    B.ec = (ekf_cfg_t){1e-5f, 1e-5f, 1.7e-3f, 1.7e-3f, 1e-4f, 0.05f, 0.1f, 1e-4f, 1e-5f, 1e-4f, 1, 1};
    ekf_init(&B.e, &B.ec, 0.001f);
    B.ins.q[0] = 0.9f;
    B.ins.q[1] = 0.1f;
    B.ins.q[2] = -0.3f;
    B.ins.q[3] = 0.2f;
    q_normalize(B.ins.q);
    q_to_r(B.R, B.ins.q);
    float sig[3][4];
    for (int i = 0; i < 4; i++) {
        sig[0][i] = B.p.fusion_sigma_gyro;
        sig[1][i] = B.p.fusion_sigma_acc;
        sig[2][i] = B.p.fusion_sigma_mag;
    }
    nav_init(&B.nav, &B.p, &B.d, (const float (*)[4])sig, 1000.0f);
}

/* fusion of one sample = gyro + accel channels with FDI (the magnetometer runs at 100 Hz: one tenth of a mag
 * channel per sample is added as a separate figure by the caller if wanted) */
__attribute__((noinline)) void bench_run_fusion(long n);
__attribute__((noinline)) void bench_run_ins(long n);
__attribute__((noinline)) void bench_run_detector(long n);
__attribute__((noinline)) void bench_run_ekf_predict(long n);
__attribute__((noinline)) void bench_run_ekf_update(long n);
__attribute__((noinline)) void bench_run_pipeline(long n);

void bench_run_fusion(long n)
{
    fdi_out_t o;
    for (long k = 0; k < n; k++) {
        /* alternate two inputs: a repeated input would be the channel step's memo, not its cost */
        const float (*z)[FU_MAX_ROWS] = (k & 1) ? B.z_alt : B.z;
        fdi_channel_step(&B.fs[0], &B.fc, &B.d, z[0], B.sig2[0], &o);
        B.sink = o.x[0];
        fdi_channel_step(&B.fs[1], &B.fc, &B.d, z[1], B.sig2[1], &o);
        B.sink = o.x[1];
    }
}

void bench_run_ins(long n)
{
    const float w[3] = {0.3f, 4.0f, -0.2f}, f[3] = {2.0f, -1.0f, 12.0f};
    for (long k = 0; k < n; k++) {
        ins_step(&B.ins, w, f, 0.001f, 9.81f, w, 1);
        B.sink = B.ins.q[0];
        if ((k & 1023) == 0) {
            B.ins.v[0] = B.ins.v[1] = B.ins.v[2] = 0.0f; /* keep the numbers bounded */
        }
    }
}

void bench_run_detector(long n)
{
    const float w[3] = {0.3f, 4.0f, -0.2f}, f[3] = {2.0f, -1.0f, 12.0f};
    for (long k = 0; k < n; k++) {
        B.sink = det_step(&B.ds, &B.dc, f, w);
    }
}

void bench_run_ekf_predict(long n)
{
    const float fn[3] = {0.3f, -0.2f, 9.9f};
    for (long k = 0; k < n; k++) {
        ekf_predict(&B.e, B.R, fn, 0.001f);
        B.sink = B.e.P[4][4];
        if ((k & 4095) == 4095) {
            ekf_init(&B.e, &B.ec, 0.001f);
        }
    }
}

void bench_run_ekf_update(long n)
{
    ekf_nominal_t nom = {&B.ins, B.bg, B.ba};
    const float fn[3] = {0.3f, -0.2f, 9.9f};
    for (int k = 0; k < 200; k++) {
        ekf_predict(&B.e, B.R, fn, 0.001f); /* a covariance as after a swing */
    }
    static float P0[EKF_NX][EKF_NX];
    memcpy(P0, B.e.P, sizeof P0);
    for (long k = 0; k < n; k++) {
        /* the same prior every time (one ZUPT of a stance sample); the 900-byte copy is part of the figure */
        memcpy(B.e.P, P0, sizeof P0);
        float y[3] = {-B.ins.v[0] - 0.01f, -B.ins.v[1], -B.ins.v[2] + 0.005f};
        B.sink = ekf_update_block(&B.e, EKF_IV, 3, 1e-4f, y, &nom, 3, B.R);
    }
}

void bench_run_pipeline(long n)
{
    nav_input_t in;
    nav_output_t o;
    for (unsigned c = 0; c < 3; c++) {
        for (unsigned j = 0; j < B.d.m; j++) {
            in.z[c][j] = B.z[c][j];
        }
    }
    for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
        in.st[i] = in.mst[i] = 0u;
    }
    for (long k = 0; k < n; k++) {
        in.t_us = 1000u * (uint64_t)B.nav.st.k;
        /* alternate still (stance, ZUPT) and moving blocks of 500 samples, magnetometer every 10th sample */
        int still = (k / 500) % 2 == 0;
        /* gyro and accel change every sample (a tiny alternating offset when still), as on a walk: a repeated
         * input would be the FDI memo's cost (the magnetometer rows stay NaN between its samples) */
        float e = (k & 1) ? 1e-5f : 0.0f;
        for (unsigned j = 0; j < B.d.m; j++) {
            in.z[0][j] = still ? e : B.z[0][j] + e;
            in.z[1][j] = still ? B.d.h[j][2] * 9.81f + e : B.z[1][j] + e;
            in.z[2][j] = (k % 10) == 0 ? B.z[2][j] : NAN;
        }
        nav_step(&B.nav, &in, &o);
        B.sink = o.p[0];
    }
}

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

typedef struct {
    const char *name;
    void (*fn)(long);
} blk_t;

int main(int argc, char **argv)
{
    long n = 20000;
    int reps = 5;
    const char *only = NULL;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--n") && i + 1 < argc) {
            n = atol(argv[++i]);
        } else if (!strcmp(argv[i], "--block") && i + 1 < argc) {
            only = argv[++i];
        } else if (!strcmp(argv[i], "--reps") && i + 1 < argc) {
            reps = atoi(argv[++i]);
        } else {
            fprintf(stderr, "usage: bench_blocks [--n N] [--reps R] [--block "
                            "fusion|ins|detector|ekf_predict|ekf_update|pipeline]\n");
            return 2;
        }
    }
    if (n < 1) {
        n = 1;
    }
    if (reps < 1) {
        reps = 1;
    }
    const blk_t blocks[] = {{"fusion", bench_run_fusion},         {"ins", bench_run_ins},
                            {"detector", bench_run_detector},     {"ekf_predict", bench_run_ekf_predict},
                            {"ekf_update", bench_run_ekf_update}, {"pipeline", bench_run_pipeline}};
    setup();
    printf("{\"n\": %ld, \"reps\": %d, \"ns_per_call\": {", n, reps);
    int first = 1, found = 0;
    for (size_t b = 0; b < sizeof blocks / sizeof blocks[0]; b++) {
        if (only && strcmp(only, blocks[b].name)) {
            continue;
        }
        found = 1;
        double best = 1e30;
        for (int rep = 0; rep < reps; rep++) { /* best of R: the least disturbed run on a shared machine */
            double t0 = now_ns();
            blocks[b].fn(n);
            double dt = (now_ns() - t0) / (double)n;
            if (dt < best) {
                best = dt;
            }
        }
        printf("%s\"%s\": %.2f", first ? "" : ", ", blocks[b].name, best);
        first = 0;
    }
    printf("}}\n");
    if (!found) {
        fprintf(stderr, "bench_blocks: unknown block '%s'\n", only);
        return 2;
    }
    return 0;
}
