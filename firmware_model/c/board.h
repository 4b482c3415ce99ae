/*
 * board.h - the board's controller: position PI + backlash compensation (BCD), C99, freestanding.
 *
 * The C port of firmware_model/board_q.py (board_init / board_reset / board_step, BoardStateQ,
 * LagStateQ), line for line and bit-exact: same formats, same rounding, same saturation, same
 * counters (docs/fixed-point.md, docs/porting.md).
 *
 *     theta  = wrap(phi_c - phi_L)                 [counts, exact modular difference]
 *     v      = theta + x                           [A = counts * 2^F]
 *     x     <- clamp(x + ki * theta, +-x_max)      [q63 accumulator, counts * 2^SX]
 *     BCD none : th1 = th2 = v
 *         bias : th1 = v + delta, th2 = v - delta
 *         cross: p = max(v, 0), n = min(v, 0)
 *                y1 <- y1 + a1 (n - y1),  y2 <- y2 + a2 (p - y2)   [q63 acc, A * 2^SL]
 *                th1 = p + y1,  th2 = n + y2
 *     w_i    = clip(round(G * th_i), +-word_max)   [int16 speed words]
 *
 * The coefficients come from Python (compile_board) as a generated `const board_coeffs_t`
 * (board_coeffs.h, `backlash-hil firmware header`); this code never computes a coefficient.
 * No float, no division, no library call, no recursion, no dynamic memory.
 *
 * Counters are uint32_t and wrap modulo 2^32 (the Python model's are unbounded): at one
 * step per millisecond n_steps wraps after 49.7 days, a saturation counter at the earliest then.
 */
#ifndef BACKLASH_BOARD_H
#define BACKLASH_BOARD_H

#include <stdint.h>
#include <stddef.h>

#include "fixedpoint.h"

/** Version stamp of the coefficient block layout; board_coeffs.h carries the value it was generated for. */
#define BOARD_COEFFS_VERSION 0x42430003u

/** Compensator codes (firmware_model.design COMP_NONE / COMP_BIAS / COMP_CROSS / COMP_FADE / COMP_ENVFADE). */
#define BOARD_COMP_NONE 0
#define BOARD_COMP_BIAS 1
#define BOARD_COMP_CROSS 2
#define BOARD_COMP_FADE 3
#define BOARD_COMP_ENVFADE 4
#define BOARD_COMP_CROSSFADE 5

/** board_init results. */
#define BOARD_OK 0
#define BOARD_E_VERSION (-1)        /* coeffs->version != BOARD_COEFFS_VERSION: regenerate board_coeffs.h */
#define BOARD_E_COEFFS (-2)         /* a coefficient outside what compile_board can produce */

/** Integer coefficients and formats (BoardCoeffs).  Angle format A = counts * 2^frac.
 *  ki_q / 2^ki_shift = Ts/Ti; x_max_q in counts * 2^ki_shift; a*_q / 2^a*_shift = lag coefficients;
 *  delta_q in A; gain_q / 2^gain_shift = speed words per A LSB.  enc_max, x_to_a, neg_delta_q are derived
 *  constants, generated too (enc_max = 2^bits - 1, x_to_a = ki_shift - frac, neg_delta_q = -delta_q).
 *  fade / envfade (docs/compensators.md): vf_q in A, kf_q / 2^kf_shift = delta / v_f, af_q / 2^af_shift the
 *  envelope lag (state lag1); crossfade: r_q / 2^r_shift = r_f (<= 1), ae_q / 2^ae_shift the peak-envelope
 *  decay (state lag2; lag1 is its one cross lag, a1). */
typedef struct {
    int64_t x_max_q;        /* integrator clamp, q63 counts * 2^SX */
    uint32_t version;       /* BOARD_COEFFS_VERSION */
    int32_t bits;           /* load encoder bits b, 8..30 */
    int32_t mode;           /* BOARD_COMP_* */
    int32_t frac;           /* F, 0..16 */
    int32_t ki_q;
    int32_t ki_shift;       /* SX */
    int32_t delta_q;
    int32_t a1_q;
    int32_t a1_shift;
    int32_t a2_q;
    int32_t a2_shift;
    int32_t gain_q;
    int32_t gain_shift;
    int32_t word_max;       /* symmetric clip of the speed words, <= 32767 */
    int32_t enc_max;
    int32_t x_to_a;
    int32_t neg_delta_q;
    int32_t vf_q;           /* fade width v_f in A */
    int32_t kf_q;           /* fade slope */
    int32_t kf_shift;       /* SF */
    int32_t af_q;           /* envelope lag coefficient */
    int32_t af_shift;       /* SE */
    int32_t r_q;            /* crossfade width share */
    int32_t r_shift;        /* SR */
    int32_t ae_q;           /* crossfade peak-envelope decay */
    int32_t ae_shift;
} board_coeffs_t;

/** First-order lag (LagStateQ): q63 accumulator acc = y * 2^shift, output y, two saturation counters. */
typedef struct {
    int64_t acc;
    int32_t y;
    uint32_t sat_e;         /* x - y beyond q31 */
    uint32_t sat_acc;       /* acc beyond q63 */
    uint32_t reserved;
} board_lag_t;

/** Everything the board keeps between samples (BoardStateQ): states, last signals, counters. */
typedef struct {
    int64_t x_acc;          /* q63 integrator, counts * 2^SX */
    board_lag_t lag1;       /* cross: y1 <- y1 + a1 (n - y1); envfade: the envelope y1 <- y1 + af (|v| - y1) */
    board_lag_t lag2;       /* cross: y2 <- y2 + a2 (p - y2) */
    int32_t theta;          /* last signals: theta [counts], v, th1, th2 [A] */
    int32_t v;
    int32_t th1;
    int32_t th2;
    int16_t w1;             /* last speed words */
    int16_t w2;
    uint32_t n_steps;
    uint32_t sat_phi_c;     /* counters: samples that saturated the signal */
    uint32_t sat_phi_l;
    uint32_t sat_v;
    uint32_t sat_x;
    uint32_t sat_th1;
    uint32_t sat_th2;
    uint32_t sat_w1;
    uint32_t sat_w2;
} board_state_t;

/* The layouts have no padding (checked): a host tool can mirror them field by field. */
FP_STATIC_ASSERT(sizeof(board_coeffs_t) == 112, board_coeffs_t_is_112_bytes);
FP_STATIC_ASSERT(sizeof(board_lag_t) == 24, board_lag_t_is_24_bytes);
FP_STATIC_ASSERT(sizeof(board_state_t) == 112, board_state_t_is_112_bytes);

/** Reset a lag to rest (acc = y = 0) and clear its counters (lag_init_q31). */
void lag_init_q31(board_lag_t *s);

/** Reset every state, signal and counter to zero (board_reset). */
void board_reset(board_state_t *st);

/** Check the coefficient block (version stamp, ranges compile_board guarantees) and reset the state.
 *  Returns BOARD_OK, BOARD_E_VERSION or BOARD_E_COEFFS; never step with a block that failed. */
int32_t board_init(board_state_t *st, const board_coeffs_t *k);

/** One control period (board_step): guidance and load-encoder counts in, two speed words out.
 *  phi_c: multi-turn guidance, q31 counts; phi_l: absolute single-turn load encoder in [0, 2^b)
 *  (outside: clipped, counted sat_phi_l).  *w1, *w2: int16 speed words clipped to +-word_max
 *  (counted sat_w1 / sat_w2).  Defined for every int32 input. */
void board_step(board_state_t *st, const board_coeffs_t *k, int32_t phi_c, int32_t phi_l,
                int16_t *w1, int16_t *w2);

/** board_step for int64 inputs (a host or a wide bus): phi_c beyond q31 saturates (counted
 *  sat_phi_c), phi_l outside [0, 2^b) is clipped (counted sat_phi_l), then board_step. */
void board_step_i64(board_state_t *st, const board_coeffs_t *k, int64_t phi_c, int64_t phi_l,
                    int16_t *w1, int16_t *w2);

#endif /* BACKLASH_BOARD_H */
