/* See ids.h: predict x = F x + G u, P = F P F' + Q; update with S = H P H' + R, K = P H' / S,
   x += K (z - H x), P = (I - K H) P. The matrices are a 4-state speed model with two slow
   disturbance states; their values do not change the cost, only the operations do. */
#include "ids.h"

static const float F[KF_N][KF_N] = {{0.905f, 0.0625f, 0.02f, 0.0f},
                                    {0.0f, 0.0f, 0.0f, 0.01f},
                                    {0.0f, 0.0f, 1.0f, 0.0f},
                                    {0.0f, 0.0f, 0.0f, 1.0f}};
static const float G[KF_N] = {0.0453f, 0.0545f, 0.0f, 0.0f};
static const float H[KF_N] = {1.0f, 0.0f, 0.0f, 0.0f};
static const float Qd[KF_N] = {1e-3f, 1e-3f, 1e-4f, 1e-4f};
static const float R = 0.8f;

static void matmul(const float a[KF_N][KF_N], const float b[KF_N][KF_N], float c[KF_N][KF_N])
{
    uint8_t i, j, k;
    for (i = 0; i < KF_N; i++)
        for (j = 0; j < KF_N; j++) {
            float acc = 0.0f;
            for (k = 0; k < KF_N; k++) acc += a[i][k] * b[k][j];
            c[i][j] = acc;
        }
}

static void transpose(const float a[KF_N][KF_N], float t[KF_N][KF_N])
{
    uint8_t i, j;
    for (i = 0; i < KF_N; i++)
        for (j = 0; j < KF_N; j++) t[j][i] = a[i][j];
}

void ids_init(ids_state_t *s)
{
    uint8_t i, j;
    for (i = 0; i < KF_N; i++) {
        s->x[i] = 0.0f;
        for (j = 0; j < KF_N; j++) s->P[i][j] = i == j ? 1.0f : 0.0f;
    }
    s->n = s->steps = 0;
}

void ids_step(ids_state_t *s, const ids_input_t *in, ids_output_t *out)
{
    float xp[KF_N], FP[KF_N][KF_N], Ft[KF_N][KF_N], PH[KF_N], K[KF_N], S = R, e;
    uint8_t i, j, k;
    for (i = 0; i < KF_N; i++) {
        float acc = G[i] * in->pwm;
        for (k = 0; k < KF_N; k++) acc += F[i][k] * s->x[k];
        xp[i] = acc;
    }
    matmul(F, (const float(*)[KF_N])s->P, FP);
    transpose(F, Ft);
    matmul((const float(*)[KF_N])FP, (const float(*)[KF_N])Ft, s->P);
    for (i = 0; i < KF_N; i++) s->P[i][i] += Qd[i];
    for (i = 0; i < KF_N; i++) {
        float acc = 0.0f;
        for (k = 0; k < KF_N; k++) acc += s->P[i][k] * H[k];
        PH[i] = acc;
    }
    for (i = 0; i < KF_N; i++) S += H[i] * PH[i];
    e = in->speed;
    for (i = 0; i < KF_N; i++) e -= H[i] * xp[i];
    for (i = 0; i < KF_N; i++) {
        K[i] = PH[i] / S;
        s->x[i] = xp[i] + K[i] * e;
    }
    for (i = 0; i < KF_N; i++)
        for (j = 0; j < KF_N; j++) {
            float hp = 0.0f;
            for (k = 0; k < KF_N; k++) hp += H[k] * s->P[k][j];
            FP[i][j] = s->P[i][j] - K[i] * hp;
        }
    for (i = 0; i < KF_N; i++)
        for (j = 0; j < KF_N; j++) s->P[i][j] = FP[i][j];
    out->flags = 0;
    out->row = -1;
    out->status = 0;
    out->sample = s->n++;
    out->power[0] = e * e / S;
}

void ids_on_frame(ids_state_t *s, uint32_t can_id, const uint8_t *data, uint8_t len, uint32_t t_us)
{
    (void)s; (void)can_id; (void)data; (void)len; (void)t_us;
}
