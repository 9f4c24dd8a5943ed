/* Host throughput of the C protocol codec (not a test): frames/s for pack+frame-encode, streaming parse+unpack,
 * CAN encode and reassembly of IMU samples. Prints one JSON object. Run by `pyranav bench protocol`. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "proto_can.h"
#include "proto_frame.h"
#include "proto_gen.h"

#define N_SAMPLES 200000u

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static uint8_t stream[N_SAMPLES * 66u];

int main(void)
{
    static proto_parser_t p;
    static proto_frame_t f;
    static proto_can_asm_t a;
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_IMU_SAMPLE;
    uint32_t x = 1u;
    size_t len = 0;
    double t0 = now_s();
    for (uint32_t i = 0; i < N_SAMPLES; i++) {
        for (size_t s = 0; s < 4; s++) {
            for (size_t k = 0; k < 3; k++) {
                x = x * 1664525u + 1013904223u;
                m.u.imu_sample.accel[s][k] = (int16_t)(x >> 20);
                m.u.imu_sample.gyro[s][k] = (int16_t)(x >> 8);
            }
        }
        len += proto_frame_encode_msg(&m, i, i * 1000u, stream + len, sizeof stream - len);
    }
    double t_enc = now_s() - t0;
    proto_parser_init(&p);
    uint32_t n_ok = 0;
    long long sum = 0;
    t0 = now_s();
    for (size_t i = 0; i < len; i++) {
        if (proto_parser_feed(&p, stream[i], &f) == 1) {
            proto_msg_t d;
            if (proto_msg_unpack(f.type, f.payload, f.payload_len, &d) == PROTO_OK) {
                n_ok++;
                sum += d.u.imu_sample.accel[0][0];
            }
        }
    }
    double t_dec = now_s() - t0;
    proto_can_frame_t fr[PROTO_CAN_MAX_FRAMES_PER_MSG];
    uint8_t payload[PROTO_MAX_PAYLOAD];
    proto_can_asm_init(&a);
    uint32_t n_can = 0, n_asm = 0;
    double t_can = 0.0, t_asm = 0.0;
    for (uint32_t i = 0; i < N_SAMPLES / 4u; i++) {
        size_t pl = proto_pack_imu_sample(&m.u.imu_sample, payload);
        double ta = now_s();
        int n = proto_can_encode(PROTO_MSG_IMU_SAMPLE, i, i * 1000u, payload, pl, fr, PROTO_CAN_MAX_FRAMES_PER_MSG);
        double tb = now_s();
        for (int k = 0; k < n; k++) {
            n_asm += proto_can_asm_feed(&a, &fr[k], &f) == 1;
        }
        t_asm += now_s() - tb;
        t_can += tb - ta;
        n_can += (uint32_t)n;
    }
    printf("{\"samples\": %u, \"serial_bytes\": %zu, \"encode_frames_per_s\": %.0f, \"decode_frames_per_s\": %.0f, "
           "\"decoded_ok\": %u, \"can_encode_samples_per_s\": %.0f, \"can_assemble_frames_per_s\": %.0f, "
           "\"can_assembled\": %u, \"checksum\": %lld}\n",
           N_SAMPLES, len, N_SAMPLES / t_enc, n_ok / t_dec, n_ok, (N_SAMPLES / 4u) / t_can, n_can / t_asm, n_asm, sum);
    return (n_ok == N_SAMPLES && n_asm == N_SAMPLES / 4u) ? 0 : 1;
}
