/* calib.c - apply calibration, derive geometry and noise weights. */
#include "calib.h"

#include "pn_math.h"

void calib_clear(calib_t *c)
{
    c->valid = 0;
    uint8_t *b = (uint8_t *)&c->blob;
    for (size_t i = 0; i < sizeof c->blob; i++) {
        b[i] = 0;
    }
}

int calib_load_blob(calib_t *c, const uint8_t *blob, size_t len)
{
    proto_calib_blob_t tmp;
    int rc = proto_calib_unpack(blob, len, &tmp);
    if (rc != PROTO_OK) {
        return rc;
    }
    c->blob = tmp;
    c->valid = 1;
    return PROTO_OK;
}

static int calib_has(const calib_t *c, unsigned sensor) { return c->valid && sensor < c->blob.n_sensors; }

void calib_apply(const calib_t *c, unsigned sensor, int kind, const int16_t raw[3], float lsb, float out[3])
{
    float v[3];
    for (int i = 0; i < 3; i++) {
        v[i] = (float)raw[i] / lsb;
    }
    if (!calib_has(c, sensor)) {
        v3_copy(out, v);
        return;
    }
    const proto_calib_sensor_t *s = &c->blob.sensor[sensor];
    const float *b = kind == CAL_ACC ? s->accel_bias : kind == CAL_GYRO ? s->gyro_bias : s->mag_hard_iron;
    const float *m = kind == CAL_ACC ? s->accel_matrix : kind == CAL_GYRO ? s->gyro_matrix : s->mag_soft_iron;
    float d[3];
    v3_sub(d, v, b);
    m3_mul_v(out, m, d);
}

float calib_apply_z(const calib_t *c, unsigned sensor, int kind, int16_t raw_z, float lsb)
{
    float v = (float)raw_z / lsb;
    if (!calib_has(c, sensor)) {
        return v;
    }
    const proto_calib_sensor_t *s = &c->blob.sensor[sensor];
    const float *b = kind == CAL_ACC ? s->accel_bias : kind == CAL_GYRO ? s->gyro_bias : s->mag_hard_iron;
    const float *m = kind == CAL_ACC ? s->accel_matrix : kind == CAL_GYRO ? s->gyro_matrix : s->mag_soft_iron;
    return m[8] * (v - b[2]);
}

void calib_geometry(const calib_t *c, const params_t *p, int n, float alpha_rad, float C[][9], float r[][3])
{
    calib_geometry_at(c, p, n, NULL, alpha_rad, C, r);
}

void calib_geometry_at(const calib_t *c, const params_t *p, int n, const uint8_t *pos, float alpha_rad, float C[][9],
                       float r[][3])
{
    int from_calib = c->valid;
    for (int i = 0; i < n; i++) {
        from_calib &= (pos ? pos[i] : i) < (int)c->blob.n_sensors;
    }
    if (from_calib) {
        for (int i = 0; i < n; i++) {
            unsigned k = pos ? pos[i] : (unsigned)i;
            q_to_r_unit(C[i], c->blob.sensor[k].q_sb);
            v3_copy(r[i], c->blob.sensor[k].lever_arm);
        }
        return;
    }
    if (n == 1) { /* a single orthogonal IMU: its axes are the body axes (reference geometry.single) */
        static const float eye[9] = {1.0f, 0.0f, 0.0f, 0.0f, 1.0f, 0.0f, 0.0f, 0.0f, 1.0f};
        for (int k = 0; k < 9; k++) {
            C[0][k] = eye[k];
        }
        v3_set(r[0], 0.0f, 0.0f, 0.0f);
        return;
    }
    const float deg = PN_PI / 180.0f;
    float alpha = alpha_rad > 0.0f ? alpha_rad : p->geom_alpha_deg * deg;
    float C4[PN_MAX_SENSORS][9], r4[PN_MAX_SENSORS][3];
    fu_pyramid(C4, r4, (int)PN_MAX_SENSORS, alpha, p->geom_azimuth0_deg * deg, p->geom_radius_m, p->geom_height_m);
    for (int i = 0; i < n; i++) {
        unsigned k = pos ? pos[i] % PN_MAX_SENSORS : (unsigned)i;
        for (int e = 0; e < 9; e++) {
            C[i][e] = C4[k][e];
        }
        v3_copy(r[i], r4[k]);
    }
}

float calib_sigma(const calib_t *c, const params_t *p, unsigned sensor, int kind)
{
    float base = kind == CAL_ACC ? p->fusion_sigma_acc : kind == CAL_GYRO ? p->fusion_sigma_gyro : p->fusion_sigma_mag;
    if (p->fusion_mode == 1u && calib_has(c, sensor)) {
        float s = c->blob.sensor[sensor].noise[kind]; /* noise = [accel, gyro, mag] */
        if (s > 0.0f && pn_isfinite(s)) {
            return s;
        }
    }
    return base;
}
