/*
 * board_host.c - host-side entry points around board.c (tests, benchmarks, the Python wrapper).
 * Not part of the firmware; freestanding C99 like it, so it also builds for the target.
 */
#include "board_host.h"

static void trace_row(const board_state_t *st, int64_t *r)
{
    r[0] = st->w1;
    r[1] = st->w2;
    r[2] = st->theta;
    r[3] = st->v;
    r[4] = st->th1;
    r[5] = st->th2;
    r[6] = st->x_acc;
    r[7] = st->lag1.acc;
    r[8] = st->lag1.y;
    r[9] = st->lag2.acc;
    r[10] = st->lag2.y;
    /* counters in firmware_model.board_q.COUNTERS order */
    r[11] = st->sat_phi_c;
    r[12] = st->sat_phi_l;
    r[13] = st->sat_v;
    r[14] = st->sat_x;
    r[15] = st->lag1.sat_e;
    r[16] = st->lag2.sat_e;
    r[17] = st->lag1.sat_acc;
    r[18] = st->lag2.sat_acc;
    r[19] = st->sat_th1;
    r[20] = st->sat_th2;
    r[21] = st->sat_w1;
    r[22] = st->sat_w2;
}

void board_run_i64(board_state_t *st, const board_coeffs_t *k, size_t n, const int64_t *phi_c,
                   const int64_t *phi_l, int16_t *w, int64_t *trace)
{
    size_t i;
    int16_t w1, w2;
    for (i = 0; i < n; i++) {
        board_step_i64(st, k, phi_c[i], phi_l[i], &w1, &w2);
        if (w != NULL) {
            w[2 * i] = w1;
            w[2 * i + 1] = w2;
        }
        if (trace != NULL)
            trace_row(st, trace + i * BOARD_TRACE_COLS);
    }
}

void board_run_i32(board_state_t *st, const board_coeffs_t *k, size_t n, const int32_t *phi_c,
                   const int32_t *phi_l, int16_t *w)
{
    size_t i;
    for (i = 0; i < n; i++)
        board_step(st, k, phi_c[i], phi_l[i], &w[2 * i], &w[2 * i + 1]);
}

uint32_t board_sizeof(int32_t which)
{
    return which == 0 ? (uint32_t)sizeof(board_coeffs_t) : (which == 1 ? (uint32_t)sizeof(board_state_t)
                                                                       : (uint32_t)sizeof(board_lag_t));
}
