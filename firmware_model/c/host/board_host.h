/* board_host.h - host-side entry points around board.c (see board_host.c). */
#ifndef BACKLASH_BOARD_HOST_H
#define BACKLASH_BOARD_HOST_H

#include "board.h"

/** Columns of one trace row: w1, w2, theta, v, th1, th2, x_acc, acc1, y1, acc2, y2, then the
 *  12 counters in firmware_model.board_q.COUNTERS order (all after the step). */
#define BOARD_TRACE_COLS 23

/** n steps of board_step_i64 over phi_c[i], phi_l[i]; w (n x 2, may be NULL) gets the words,
 *  trace (n x BOARD_TRACE_COLS, row-major, may be NULL) the signals, states and counters. */
void board_run_i64(board_state_t *st, const board_coeffs_t *k, size_t n, const int64_t *phi_c,
                   const int64_t *phi_l, int16_t *w, int64_t *trace);

/** n steps of board_step (int32 inputs, the firmware's types); w is n x 2. */
void board_run_i32(board_state_t *st, const board_coeffs_t *k, size_t n, const int32_t *phi_c,
                   const int32_t *phi_l, int16_t *w);

/** sizeof(board_coeffs_t) (which = 0), sizeof(board_state_t) (1), sizeof(board_lag_t) (2). */
uint32_t board_sizeof(int32_t which);

#endif
