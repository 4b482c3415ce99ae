/*
 * fixedpoint_export.c - every static inline helper of fixedpoint.h as an exported function
 * (prefix fx_), so that the tests call the very C code the board inlines.  Host only.
 */
#include "fixedpoint.h"

int64_t fx_ssat(int64_t x, int bits) { return ssat(x, bits); }
int32_t fx_ssat32(int64_t x) { return ssat32(x); }
int64_t fx_clip_sym(int64_t x, int64_t m) { return clip_sym(x, m); }
int64_t fx_clip_int(int64_t x, int64_t lo, int64_t hi) { return clip_int(x, lo, hi); }
int32_t fx_add_q31(int32_t a, int32_t b) { return add_q31(a, b); }
int32_t fx_sub_q31(int32_t a, int32_t b) { return sub_q31(a, b); }
int32_t fx_mult_q31(int32_t a, int32_t b) { return mult_q31(a, b); }
int32_t fx_mult_rnd_q31(int32_t a, int32_t b) { return mult_rnd_q31(a, b); }
int32_t fx_shift_q31(int32_t a, int n) { return shift_q31(a, n); }
int32_t fx_clip_q31(int32_t a, int32_t lo, int32_t hi) { return clip_q31(a, lo, hi); }
int32_t fx_negate_q31(int32_t a) { return negate_q31(a); }
int32_t fx_abs_q31(int32_t a) { return abs_q31(a); }
int32_t fx_offset_q31(int32_t a, int32_t off) { return offset_q31(a, off); }
int32_t fx_scale_q31(int32_t a, int32_t s, int shift) { return scale_q31(a, s, shift); }
int16_t fx_add_q15(int16_t a, int16_t b) { return add_q15(a, b); }
int16_t fx_sub_q15(int16_t a, int16_t b) { return sub_q15(a, b); }
int16_t fx_mult_q15(int16_t a, int16_t b) { return mult_q15(a, b); }
int16_t fx_shift_q15(int16_t a, int n) { return shift_q15(a, n); }
int16_t fx_clip_q15(int16_t a, int16_t lo, int16_t hi) { return clip_q15(a, lo, hi); }
int16_t fx_negate_q15(int16_t a) { return negate_q15(a); }
int64_t fx_mul_q31_q63(int32_t a, int32_t b) { return mul_q31_q63(a, b); }
int64_t fx_add_sat_q63(int64_t a, int64_t b) { return add_sat_q63(a, b); }
int64_t fx_mac_q63(int64_t acc, int32_t a, int32_t b) { return mac_q63(acc, a, b); }
int64_t fx_asr_q63(int64_t x, int n) { return asr_q63(x, n); }
int64_t fx_rshift_rnd_q63(int64_t x, int n) { return rshift_rnd_q63(x, n); }
int64_t fx_mul_shift_rnd_q63(int32_t a, int32_t b, int n) { return mul_shift_rnd_q63(a, b, n); }
int32_t fx_wrap_diff_counts(int32_t a, int32_t b, int bits) { return wrap_diff_counts(a, b, bits); }

/* fused helpers: out[] receives the tuple of the Python helper, in its order */
void fx_lag_q63(int64_t acc, int32_t y, int32_t a, int32_t x, int n, int64_t *out)
{
    uint32_t se, sa;
    const int32_t yn = lag_q63(&acc, y, a, x, n, &se, &sa);
    out[0] = acc;
    out[1] = yn;
    out[2] = se;
    out[3] = sa;
}

void fx_mul_shift_rnd_clip(int32_t a, int32_t b, int n, int32_t m, int64_t *out)
{
    uint32_t s;
    out[0] = mul_shift_rnd_clip(a, b, n, m, &s);
    out[1] = s;
}

void fx_pi_q63(int32_t theta, int f, int64_t acc, int n, int32_t ki, int64_t lim, int64_t *out)
{
    int32_t v;
    int64_t acc_n;
    uint32_t sv, sx;
    pi_q63(theta, f, acc, n, ki, lim, &v, &acc_n, &sv, &sx);
    out[0] = v;
    out[1] = acc_n;
    out[2] = sv;
    out[3] = sx;
}

void fx_add_mul_shift_rnd_clip(int32_t a, int32_t b, int32_t g, int n, int32_t m, int64_t *out)
{
    int32_t th;
    uint32_t st, sw;
    const int32_t w = add_mul_shift_rnd_clip(a, b, g, n, m, &th, &st, &sw);
    out[0] = th;
    out[1] = w;
    out[2] = st;
    out[3] = sw;
}
