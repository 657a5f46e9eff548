/* The anchor of bench/codegen.py: a Kalman filter that propagates its covariance every step, 4
   states and 1 output in float32, written the way TinyEKF computes one (generic matrix loops
   over RAM arrays), behind the generated IDS's API so that toolchain/codegen/c_harness's AVR firmware and runner
   measure it the same way. Not part of idtool. */
#ifndef IDS_H
#define IDS_H
#include <stdint.h>

#define IDS_SIGNALS 4
#define IDS_LOOPS 1
#define KF_N 4

typedef float ids_value_t;
typedef struct {
    float setpoint, speed, pwm, current; /* the DC motor's signals: u = pwm, z = speed */
} ids_input_t;
typedef struct {
    uint8_t flags;
    int8_t row;
    uint8_t status;
    uint32_t sample;
    float power[IDS_LOOPS]; /* innovation^2 / S */
} ids_output_t;
typedef struct {
    float x[KF_N];
    float P[KF_N][KF_N];
    uint32_t n, steps;
    ids_output_t out;
} ids_state_t;

void ids_init(ids_state_t *s);
void ids_step(ids_state_t *s, const ids_input_t *in, ids_output_t *out);
void ids_on_frame(ids_state_t *s, uint32_t can_id, const uint8_t *data, uint8_t len, uint32_t t_us);
#endif
