/* detector.h - stance (zero-velocity) detectors on a trailing window (reference/SPEC.md section 6). */
#ifndef PYRANAV_DETECTOR_H
#define PYRANAV_DETECTOR_H

#include <stdint.h>

#define DET_MAX_WINDOW 32u

/* Values of the detector_type parameter (protocols/params.yaml). */
typedef enum { DET_GLRT = 0, DET_MV = 1, DET_MAG = 2, DET_ARE = 3 } det_type_t;

typedef struct {
    uint8_t type;     /* det_type_t */
    uint8_t window;   /* W, 1..DET_MAX_WINDOW */
    float sigma_a;    /* m/s^2 */
    float sigma_w;    /* rad/s */
    float gamma;      /* threshold on T */
    float g;          /* gravity magnitude */
} det_cfg_t;

typedef struct {
    float ring_f[DET_MAX_WINDOW][3];
    float ring_w[DET_MAX_WINDOW][3];
    uint32_t n_pushed;
    uint8_t head;
} det_state_t;

void det_reset(det_state_t *d);
/* Push one bias-corrected sample; returns the statistic T of the window, NaN while fewer than W were pushed. */
float det_step(det_state_t *d, const det_cfg_t *c, const float f_hat[3], const float w_hat[3]);
/* Decision: stance when the window is not yet full or T < gamma. */
int det_decide(const det_cfg_t *c, float T);

#endif
