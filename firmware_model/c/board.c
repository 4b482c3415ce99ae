/*
 * board.c - the board step, C port of firmware_model/board_q.py (see board.h).
 */
#include "board.h"

void lag_init_q31(board_lag_t *s)
{
    s->acc = 0;
    s->y = 0;
    s->sat_e = 0u;
    s->sat_acc = 0u;
    s->reserved = 0u;
}

/* Count one saturation: a branch, so that the common (unsaturated) path costs no memory access.
 * BOARD_MEASURE_NO_COUNTERS (a measurement build only, never a firmware) drops the counting, so that
 * the instruction count of the bookkeeping can be measured as a difference (docs/porting.md). */
static inline void count(uint32_t *counter, uint32_t flag)
{
#ifdef BOARD_MEASURE_NO_COUNTERS
    (void)counter;
    (void)flag;
#else
    if (flag)
        *counter += 1u;
#endif
}

/* One lag step (lag_step_q31): acc += a_q * (x - y) exactly (q63, saturating); y = rnd(acc >> shift). */
static inline int32_t lag_step_q31(board_lag_t *s, int32_t a_q, int shift, int32_t x)
{
    uint32_t se, sa;
    const int32_t y = lag_q63(&s->acc, s->y, a_q, x, shift, &se, &sa);
    s->y = y;
    count(&s->sat_e, se);
    count(&s->sat_acc, sa);
    return y;
}

/* Lag step through a call: the new BCDs share one copy (the cross scheme keeps its inlined two). */
__attribute__((noinline)) static int32_t lag_step_call(board_lag_t *s, int32_t a_q, int shift, int32_t x)
{
    return lag_step_q31(s, a_q, shift, x);
}

void board_reset(board_state_t *st)
{
    st->x_acc = 0;
    lag_init_q31(&st->lag1);
    lag_init_q31(&st->lag2);
    st->theta = 0;
    st->v = 0;
    st->th1 = 0;
    st->th2 = 0;
    st->w1 = 0;
    st->w2 = 0;
    st->n_steps = 0u;
    st->sat_phi_c = 0u;
    st->sat_phi_l = 0u;
    st->sat_v = 0u;
    st->sat_x = 0u;
    st->sat_th1 = 0u;
    st->sat_th2 = 0u;
    st->sat_w1 = 0u;
    st->sat_w2 = 0u;
}

static bool shift_ok(int32_t s) { return s >= 1 && s <= 62; }

/* The ranges compile_board guarantees (a check, never a computation of a coefficient). */
static bool coeffs_ok(const board_coeffs_t *k)
{
    if (k->bits < 8 || k->bits > 30 || k->enc_max != (int32_t)((1u << k->bits) - 1u))
        return false;
    if (k->mode < BOARD_COMP_NONE || k->mode > BOARD_COMP_CROSSFADE)
        return false;
    if (k->frac < 0 || k->frac > 16 || !shift_ok(k->ki_shift) || k->x_to_a != k->ki_shift - k->frac
        || !shift_ok(k->x_to_a))
        return false;
    if (!shift_ok(k->a1_shift) || !shift_ok(k->a2_shift) || !shift_ok(k->gain_shift))
        return false;
    if (k->x_max_q < 0 || k->x_max_q == INT64_MAX || rshift_rnd_q63(k->x_max_q, k->x_to_a) > INT32_MAX)
        return false;
    if (k->delta_q < 0 || k->neg_delta_q != -k->delta_q)
        return false;
    if (k->vf_q < 1 || k->kf_q < 0 || !shift_ok(k->kf_shift) || k->af_q < 0 || !shift_ok(k->af_shift)
        || rshift_rnd_q63((int64_t)k->kf_q * k->vf_q, k->kf_shift) > INT32_MAX)
        return false;
    if (!shift_ok(k->r_shift) || k->r_q < 0 || (int64_t)k->r_q > ((int64_t)1 << k->r_shift) || k->ae_q < 0
        || !shift_ok(k->ae_shift))
        return false;
    return k->word_max >= 0 && k->word_max <= INT16_MAX;
}

int32_t board_init(board_state_t *st, const board_coeffs_t *k)
{
    board_reset(st);
    if (k->version != BOARD_COEFFS_VERSION)
        return BOARD_E_VERSION;
    return coeffs_ok(k) ? BOARD_OK : BOARD_E_COEFFS;
}

/* Each two-channel BCD yields the summands of th1 = a1 + b1 and th2 = a2 + b2; bcd_out (once in the step)
 * adds them saturating and scales them to speed words. */
typedef struct {
    int32_t a1, b1, a2, b2;
} bcd_terms_t;

/* BCD cross: lags on the negative / positive part of v, th1 = p + y1, th2 = n + y2. */
static inline void bcd_cross(board_state_t *st, const board_coeffs_t *k, int32_t v, bcd_terms_t *t)
{
    t->a1 = v > 0 ? v : 0;
    t->a2 = v < 0 ? v : 0;
    t->b1 = lag_step_q31(&st->lag1, k->a1_q, k->a1_shift, t->a2);
    t->b2 = lag_step_q31(&st->lag2, k->a2_q, k->a2_shift, t->a1);
}

/* BCD fade / envfade: a = |v| (envfade: a = envelope y1 <- y1 + af (|v| - y1)), b = rnd(kf (vf - min(a, vf)) >> SF),
 * th1 = v + b, th2 = v + (-b).  0 <= b <= rnd(kf vf >> SF) <= INT32_MAX (coeffs_ok): no saturation in b. */
static inline void bcd_fade(board_state_t *st, const board_coeffs_t *k, int32_t v, bcd_terms_t *t)
{
    int32_t a = abs_q31(v);
    if (k->mode == BOARD_COMP_ENVFADE)
        a = lag_step_call(&st->lag1, k->af_q, k->af_shift, a);
    const int32_t b = (int32_t)rshift_rnd_q63((int64_t)k->kf_q * (k->vf_q - (a < k->vf_q ? a : k->vf_q)), k->kf_shift);
    t->a1 = v;
    t->b1 = b;
    t->a2 = v;
    t->b2 = -b;
}

/* floor(n / d) for n < 2^31, 1 <= d < 2^15 and n / d <= 2^16.  The sources use no division operator and the
 * Cortex-M build links against nothing: the hardware UDIV where the core has one (ARMv7-M, __ARM_FEATURE_IDIV),
 * else 17 restoring shift-subtract steps (the same floor quotient). */
static inline uint32_t udiv_u17(uint32_t n, uint32_t d)
{
#if defined(__ARM_FEATURE_IDIV) && defined(__thumb2__)
    uint32_t q;
    __asm__("udiv %0, %1, %2" : "=r"(q) : "r"(n), "r"(d));
    return q;
#else
    uint32_t r = n >> 17;                                   /* < d (n / d <= 2^16) */
    uint32_t q = 0u;
    for (int i = 16; i >= 0; --i) {
        r = (r << 1) | ((n >> i) & 1u);                     /* < 2 d < 2^16 */
        if (r >= d) {
            r -= d;
            q |= 1u << i;
        }
    }
    return q;
#endif
}

/* crossfade_bias_q31: b = rnd(delta u >> 16), u = floor(((w - m) >> s << 16) / (w >> s)), s = max(0, bitlen(w) - 15),
 * 0 <= m <= w, 1 <= w < 2^31 (so (w - m) >> s <= w >> s < 2^15 and u <= 2^16). */
static inline int32_t crossfade_bias_q31(int32_t m, int32_t w, int32_t delta)
{
    const int bl = 32 - __builtin_clz((uint32_t)w);
    const int s = bl > 15 ? bl - 15 : 0;
    const uint32_t u = udiv_u17(((uint32_t)(w - m) >> s) << 16, (uint32_t)w >> s);
    return (int32_t)rshift_rnd_q63((int64_t)delta * u, 16);
}

/* BCD crossfade: y1 = Lag(v) (lag1); E = max(|v|, decayed E) (lag2, never saturates); w = max(vf, rnd(r E >> SR));
 * b = delta (w - min(|v|, w)) / w by crossfade_bias_q31 (0 <= b <= delta); th1 = p + min(y1, 0) + b,
 * th2 = n + max(y1, 0) - b (the two-term sums have operands of opposite signs: no overflow). */
static inline void bcd_crossfade(board_state_t *st, const board_coeffs_t *k, int32_t v, bcd_terms_t *t)
{
    uint32_t se, sa;
    const int32_t a = abs_q31(v);
    const int32_t y1 = lag_step_call(&st->lag1, k->a1_q, k->a1_shift, v);
    int32_t e = lag_q63(&st->lag2.acc, st->lag2.y, k->ae_q, 0, k->ae_shift, &se, &sa);
    if (a > e) {
        e = a;
        st->lag2.acc = (int64_t)a << k->ae_shift;
    }
    st->lag2.y = e;
    int32_t w = (int32_t)rshift_rnd_q63((int64_t)k->r_q * e, k->r_shift);
    if (w < k->vf_q)
        w = k->vf_q;
    const int32_t b = crossfade_bias_q31(a < w ? a : w, w, k->delta_q);
    t->a1 = (v > 0 ? v : 0) + (y1 < 0 ? y1 : 0);
    t->b1 = b;
    t->a2 = (v < 0 ? v : 0) + (y1 > 0 ? y1 : 0);
    t->b2 = -b;
}

/* th_i = add_q31(a_i, b_i), w_i = clip(rnd(gain th_i)), with their counters. */
static inline void bcd_out(board_state_t *st, const board_coeffs_t *k, const bcd_terms_t *t, int32_t *w1, int32_t *w2)
{
    uint32_t st1, st2, sw1, sw2;
    *w1 = add_mul_shift_rnd_clip(t->a1, t->b1, k->gain_q, k->gain_shift, k->word_max, &st->th1, &st1, &sw1);
    *w2 = add_mul_shift_rnd_clip(t->a2, t->b2, k->gain_q, k->gain_shift, k->word_max, &st->th2, &st2, &sw2);
    count(&st->sat_th1, st1);
    count(&st->sat_th2, st2);
    count(&st->sat_w1, sw1);
    count(&st->sat_w2, sw2);
}

/* BCD none: th1 = th2 = v, one word (w2 = w1, same counter). */
static inline void bcd_none(board_state_t *st, const board_coeffs_t *k, int32_t v, int32_t *w1, int32_t *w2)
{
    uint32_t sw;
    st->th1 = v;
    st->th2 = v;
    *w1 = mul_shift_rnd_clip(k->gain_q, v, k->gain_shift, k->word_max, &sw);
    *w2 = *w1;
    count(&st->sat_w1, sw);
    count(&st->sat_w2, sw);
}

void board_step(board_state_t *st, const board_coeffs_t *k, int32_t phi_c, int32_t phi_l,
                int16_t *w1, int16_t *w2)
{
    uint32_t sat_v, sat_x;
    int32_t v, o1, o2;
    int64_t x_acc;
    int32_t l = phi_l;
    if (l < 0 || l > k->enc_max) {                         /* load encoder outside [0, 2^b) */
        l = (int32_t)clip_int(l, 0, k->enc_max);
        st->sat_phi_l += 1u;
    }
    /* position error (exact, modular) and PI: v uses the integrator before its update */
    const int32_t theta = wrap_diff_counts(phi_c, l, k->bits);
    pi_q63(theta, k->frac, st->x_acc, k->x_to_a, k->ki_q, k->x_max_q, &v, &x_acc, &sat_v, &sat_x);
    st->x_acc = x_acc;
    count(&st->sat_v, sat_v);
    count(&st->sat_x, sat_x);
    if (k->mode == BOARD_COMP_NONE) {
        bcd_none(st, k, v, &o1, &o2);
    } else {
        bcd_terms_t t;
        if (k->mode == BOARD_COMP_CROSS) {
            bcd_cross(st, k, v, &t);
        } else if (k->mode == BOARD_COMP_BIAS) {        /* th1 = v + delta, th2 = v + (-delta) */
            t.a1 = v;
            t.b1 = k->delta_q;
            t.a2 = v;
            t.b2 = k->neg_delta_q;
        } else if (k->mode == BOARD_COMP_CROSSFADE) {
            bcd_crossfade(st, k, v, &t);
        } else {
            bcd_fade(st, k, v, &t);
        }
        bcd_out(st, k, &t, &o1, &o2);
    }
    st->theta = theta;
    st->v = v;
    st->w1 = (int16_t)o1;                                   /* |o| <= word_max <= INT16_MAX */
    st->w2 = (int16_t)o2;
    st->n_steps += 1u;
    *w1 = st->w1;
    *w2 = st->w2;
}

void board_step_i64(board_state_t *st, const board_coeffs_t *k, int64_t phi_c, int64_t phi_l,
                    int16_t *w1, int16_t *w2)
{
    int32_t c, l;
    if (phi_c < INT32_MIN || phi_c > INT32_MAX) {
        st->sat_phi_c += 1u;
    }
    c = ssat32(phi_c);
    if (phi_l < 0 || phi_l > k->enc_max) {
        st->sat_phi_l += 1u;
    }
    l = (int32_t)clip_int(phi_l, 0, k->enc_max);
    board_step(st, k, c, l, w1, w2);
}
