/* calib.h - per-sensor calibration (bias, scale/misalignment matrix, mounting rotation, lever arm, noise) from the
 * calibration blob of protocols/messages.yaml (proto_calib_blob_t), and the array geometry it implies. */
#ifndef PYRANAV_CALIB_H
#define PYRANAV_CALIB_H

#include "fusion.h"
#include "params_gen.h"
#include "proto_gen.h"

#define CAL_ACC  0
#define CAL_GYRO 1
#define CAL_MAG  2

typedef struct {
    uint8_t valid;              /* 0 = no calibration: counts / lsb only, nominal geometry from the parameters */
    proto_calib_blob_t blob;
} calib_t;

void calib_clear(calib_t *c);
/* Validate and adopt a packed blob (PROTO_OK or PROTO_ERR_CALIB_*; *c unchanged on error). */
int calib_load_blob(calib_t *c, const uint8_t *blob, size_t len);

/* SI value in the sensor's own axes: v = raw / lsb, then M (v - b) for accel/gyro, soft (v - hard) for mag.
 * lsb = counts per SI unit (stream_config). A non-finite or zero lsb gives NaN. */
void calib_apply(const calib_t *c, unsigned sensor, int kind, const int16_t raw[3], float lsb, float out[3]);
/* Face-normal (sensor z) only, for compact samples: z = M[2][2] (raw / lsb - b_z) (cross-axis terms need the
 * other axes, which compact samples do not carry). */
float calib_apply_z(const calib_t *c, unsigned sensor, int kind, int16_t raw_z, float lsb);

/* Geometry for n sensors: calibration mounting rotations q_sb and lever arms when valid, else one orthogonal IMU
 * (n = 1: C = I, r = 0) or the pyramid from the geom_* parameters (alpha from alpha_rad if > 0). */
void calib_geometry(const calib_t *c, const params_t *p, int n, float alpha_rad, float C[][9], float r[][3]);
/* The same for stream sensors 0..n-1 at array positions pos[i] (pyramid face / calibration record; NULL = i). */
void calib_geometry_at(const calib_t *c, const params_t *p, int n, const uint8_t *pos, float alpha_rad, float C[][9],
                       float r[][3]);

/* Per-sensor noise sigma of a channel for the fusion weights: calibration noise when fusion_mode = 1 (WLS) and the
 * calibration gives a positive value, else the fusion_sigma_* parameter. */
float calib_sigma(const calib_t *c, const params_t *p, unsigned sensor, int kind);

#endif
