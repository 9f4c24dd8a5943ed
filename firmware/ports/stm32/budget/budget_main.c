/* budget_main.c - instruction budget of the navigation core on the Cortex-M4F, run in QEMU with -icount shift=0
 * (one instruction = 1 ns of virtual time) and semihosting.
 *
 * QEMU's STM32 timers run at 1 GHz of virtual time, so with shift=0 TIM2 counts exactly one tick per executed
 * instruction. The image reads budget_input.bin (serial bytes as the bench would send them: configuration
 * commands, then a four-sensor walk) from QEMU's working directory, feeds it frame by frame into the core
 * (app_on_serial_rx + app_poll, exactly as the board's main loop does) and attributes instructions
 *   - per block of nav_step through the PN_NAV_MARK hooks (fusion+FDI, INS, detector, EKF predict, EKF update),
 *   - per sample for the whole pipeline (frame decode, calibration, nav_step, output encoding), split into
 *     app_on_serial_rx and app_poll, for navigating and aligning samples apart (sums, means and maxima),
 *   - per magnetometer frame (it arrives between two samples at 100 Hz: decode and app_on_mag),
 * then prints one JSON object on stdout and exits with 0 (or 1 when the input could not be processed). */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "app.h"
#include "budget.h"
#include "regs.h"
#include "semihost.h"

#define N_BLOCKS    7
#define MAX_SAMPLES 16384u

typedef struct {
    uint64_t sum;
    uint32_t n, max;
} acc_t;

typedef struct {
    uint32_t last, overhead;
    uint32_t cur[N_BLOCKS];
    int hit[N_BLOCKS];
    acc_t blk[N_BLOCKS];     /* per nav_step in which the block ran */
    acc_t nav;               /* nav_step total, samples that ran the INS (navigating) */
    acc_t pipe;              /* whole pipeline per sample (navigating samples) */
    acc_t pipe_align;        /* whole pipeline per sample while aligning */
    acc_t rx, poll;          /* navigating samples: app_on_serial_rx (parse, decode) and app_poll (the rest) */
    acc_t decode;            /* the same frame through a scratch proto_parser_t: COBS + CRC + header check */
    acc_t mag;               /* magnetometer frames (between samples, 100 Hz): reception to the end of app_poll */
    uint32_t per_sample[MAX_SAMPLES];
    uint32_t n_per_sample;
} budget_t;

/* The marks are a macro inside the core with no context argument, so the accumulator is file-scope state of this
 * measurement image (never part of a firmware image). */
static budget_t B;

static inline uint32_t now(void) { return TIM2_CNT; }

void pn_budget_mark(int block)
{
    uint32_t t = now();
    if (block != NAV_MARK_START) {
        uint32_t d = t - B.last;
        B.cur[block] += d > B.overhead ? d - B.overhead : 0u;
        B.hit[block] = 1;
    }
    B.last = now();
}

static void acc_add(acc_t *a, uint32_t v)
{
    a->sum += v;
    a->n++;
    if (v > a->max) {
        a->max = v;
    }
}

static uint64_t p_time(void *ctx)
{
    (void)ctx;
    return 0u;
}

static size_t p_write(void *ctx, const uint8_t *b, size_t n)
{
    (void)b;
    *(uint32_t *)ctx += (uint32_t)n;
    return n;
}

static int cmp_u32(const void *a, const void *b)
{
    uint32_t x = *(const uint32_t *)a, y = *(const uint32_t *)b;
    return (x > y) - (x < y);
}

static void print_acc(const char *name, const acc_t *a, int comma)
{
    printf("\"%s\": {\"n\": %lu, \"sum\": %llu, \"mean\": %.1f, \"max\": %lu}%s", name, (unsigned long)a->n,
           (unsigned long long)a->sum, a->n ? (double)a->sum / (double)a->n : 0.0, (unsigned long)a->max,
           comma ? ", " : "");
}

static app_t app;
static uint8_t frame[1024];
static proto_parser_t scratch;
static proto_frame_t scratch_frame;

/* TIM2 free-running at one tick per instruction; the cost of a START/END mark pair with nothing in between is
 * measured (best of 8) and subtracted from every block */
static void timer_start(void)
{
    RCC_APB1ENR |= RCC_APB1ENR_TIM2;
    TIM2_PSC = 0u;
    TIM2_ARR = 0xFFFFFFFFu;
    TIM2_EGR = TIM_EGR_UG;
    TIM2_CR1 = TIM_CR1_CEN;
    B.overhead = 0u;
    uint32_t best = 0xFFFFFFFFu;
    for (int i = 0; i < 8; ++i) {
        pn_budget_mark(NAV_MARK_START);
        B.cur[NAV_MARK_END] = 0u;
        pn_budget_mark(NAV_MARK_END);
        if (B.cur[NAV_MARK_END] < best) {
            best = B.cur[NAV_MARK_END];
        }
    }
    B.overhead = best;
    memset(B.cur, 0, sizeof B.cur);
    memset(B.hit, 0, sizeof B.hit);
}

/* the app as the board runs it, its output counted (not sent) */
static int app_start(uint32_t *out_bytes)
{
    static pn_port_t port;
    port.ctx = out_bytes;
    port.time_us = p_time;
    port.serial_write = p_write;
    port.build.version = "budget";
    port.build.git_hash = PN_GIT_HASH;
    port.build.build_id = "stm32-budget";
    port.build.target = "stm32-qemu";
    proto_parser_init(&scratch);
    app_cfg_t cfg;
    app_cfg_default(&cfg);
    return app_init(&app, &port, &cfg);
}

/* One complete frame, measured from reception to the end of app_poll. Returns 1 for an aligning sample, else 0
 * (a navigating sample is accumulated; a command or magnetometer frame is not). */
static int measure_frame(size_t len)
{
    uint32_t before_samples = app.h.samples;
    uint32_t d0 = now();
    for (size_t i = 0u; i < len;) { /* the app's path: proto_parser_feed_buf */
        size_t used = 0u;
        (void)proto_parser_feed_buf(&scratch, frame + i, len - i, &used, &scratch_frame);
        i += used;
    }
    uint32_t t_decode = now() - d0;
    memset(B.cur, 0, sizeof B.cur);
    memset(B.hit, 0, sizeof B.hit);
    uint32_t t0 = now();
    app_on_serial_rx(&app, frame, len);
    uint32_t t1 = now();
    while (app_poll(&app) > 0) {
    }
    uint32_t total = now() - t0;
    if (app.h.samples == before_samples) {
        if (scratch_frame.type == PROTO_MSG_MAG_SAMPLE) {
            acc_add(&B.mag, total);
        }
        return 0; /* a command or magnetometer frame */
    }
    if (!B.hit[NAV_MARK_INS]) {
        acc_add(&B.pipe_align, total);
        return 1;
    }
    acc_add(&B.pipe, total);
    acc_add(&B.rx, t1 - t0);
    acc_add(&B.decode, t_decode);
    acc_add(&B.poll, total - (t1 - t0));
    if (B.n_per_sample < MAX_SAMPLES) {
        B.per_sample[B.n_per_sample++] = total;
    }
    uint32_t nav_total = 0u;
    for (int b = NAV_MARK_FUSION; b < N_BLOCKS; ++b) {
        nav_total += B.cur[b];
        if (B.hit[b]) {
            acc_add(&B.blk[b], B.cur[b]);
        }
    }
    acc_add(&B.nav, nav_total);
    return 0;
}

static void print_report(uint32_t frames, uint32_t n_align, uint32_t out_bytes)
{
    qsort(B.per_sample, B.n_per_sample, sizeof B.per_sample[0], cmp_u32);
    uint32_t p50 = B.per_sample[B.n_per_sample / 2u];
    uint32_t p99 = B.per_sample[(B.n_per_sample * 99u) / 100u];
    printf("{\"frames\": %lu, \"samples\": %lu, \"aligning_samples\": %lu, \"mark_overhead\": %lu, "
           "\"output_bytes\": %lu, ",
           (unsigned long)frames, (unsigned long)app.h.samples, (unsigned long)n_align, (unsigned long)B.overhead,
           (unsigned long)out_bytes);
    printf("\"blocks\": {");
    print_acc("fusion", &B.blk[NAV_MARK_FUSION], 1);
    print_acc("ins", &B.blk[NAV_MARK_INS], 1);
    print_acc("detector", &B.blk[NAV_MARK_DETECTOR], 1);
    print_acc("ekf_predict", &B.blk[NAV_MARK_PREDICT], 1);
    print_acc("ekf_update", &B.blk[NAV_MARK_UPDATE], 1);
    print_acc("output", &B.blk[NAV_MARK_END], 0);
    printf("}, ");
    print_acc("nav_step", &B.nav, 1);
    print_acc("pipeline_aligning", &B.pipe_align, 1);
    print_acc("app_on_serial_rx", &B.rx, 1);
    print_acc("app_poll", &B.poll, 1);
    print_acc("frame_decode", &B.decode, 1);
    print_acc("mag_frame", &B.mag, 1);
    printf("\"pipeline\": {\"n\": %lu, \"sum\": %llu, \"mean\": %.1f, \"p50\": %lu, \"p99\": %lu, "
           "\"max\": %lu}}\n",
           (unsigned long)B.pipe.n, (unsigned long long)B.pipe.sum, (double)B.pipe.sum / (double)B.pipe.n,
           (unsigned long)p50, (unsigned long)p99, (unsigned long)B.pipe.max);
}

int pn_suite_main(void)
{
    timer_start();
    FILE *f = fopen("budget_input.bin", "rb");
    if (!f) {
        printf("{\"error\": \"cannot open budget_input.bin in QEMU's working directory\"}\n");
        return 1;
    }
    uint32_t out_bytes = 0u;
    if (app_start(&out_bytes) < 0) {
        printf("{\"error\": \"app_init failed\"}\n");
        fclose(f);
        return 1;
    }
    uint32_t frames = 0u, n_align = 0u;
    size_t len = 0u;
    int c;
    while ((c = fgetc(f)) != EOF) {
        if (len < sizeof frame) {
            frame[len++] = (uint8_t)c;
        }
        if (c != 0) {
            continue;
        }
        n_align += (uint32_t)measure_frame(len);
        len = 0u;
        frames++;
    }
    fclose(f);
    if (B.pipe.n == 0u) {
        printf("{\"error\": \"no navigating samples in the input (%lu frames)\"}\n", (unsigned long)frames);
        return 1;
    }
    print_report(frames, n_align, out_bytes);
    return 0;
}
