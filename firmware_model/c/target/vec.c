/* vec.c - golden-vector service of the PIL firmware; see vec.h. */
#include "vec.h"

#include "board.h"
#include "systick.h"

#define VEC_PAGE 40u
#define VEC_PAGES ((uint32_t)((sizeof(board_coeffs_t) + VEC_PAGE - 1u) / VEC_PAGE))

static board_coeffs_t vk;
static board_state_t vst;
static uint8_t pages_seen;              /* bit p: page p of the block received */
static uint8_t loaded;

static void put(uint8_t *d, uint32_t *i, uint64_t v, uint32_t n)
{
    uint32_t b;
    for (b = 0; b < n; b++) {
        d[(*i)++] = (uint8_t)((v >> (8u * b)) & 0xFFu);
    }
}

static int64_t get_i64(const uint8_t *p)
{
    uint64_t u = 0;
    uint32_t b;
    for (b = 0; b < 8u; b++) {
        u |= (uint64_t)p[b] << (8u * b);
    }
    /* two's complement reinterpretation without an implementation-defined conversion */
    return u <= (uint64_t)INT64_MAX ? (int64_t)u : -(int64_t)(~u) - 1;
}

static uint32_t page_len(uint32_t page)
{
    uint32_t rest = (uint32_t)sizeof(board_coeffs_t) - VEC_PAGE * page;
    return rest < VEC_PAGE ? rest : VEC_PAGE;
}

static void ack(int32_t status, vec_send_fn send)
{
    uint8_t d[4];
    uint32_t i = 0;
    put(d, &i, (uint64_t)(uint32_t)status, 4u);
    send(VEC_T_ACK, d, 4u);
}

static uint32_t sat_sum(const board_state_t *s)
{
    return s->sat_phi_c + s->sat_phi_l + s->sat_v + s->sat_x + s->lag1.sat_e + s->lag2.sat_e +
           s->lag1.sat_acc + s->lag2.sat_acc + s->sat_th1 + s->sat_th2 + s->sat_w1 + s->sat_w2;
}

/* The same call as board_step with an empty body (one `bx lr`): the measuring window's own cost. */
__attribute__((noipa)) static void empty_step(board_state_t *st, const board_coeffs_t *k, int32_t phi_c,
                                              int32_t phi_l, int16_t *w1, int16_t *w2)
{
    (void)st;
    (void)k;
    (void)phi_c;
    (void)phi_l;
    (void)w1;
    (void)w2;
}

static int fits32(int64_t v)
{
    return v >= INT32_MIN && v <= INT32_MAX;
}

/* int32 inputs: board_step, measured (instructions of the call, entry to return, as unicorn counts
 * them: window - empty window + the empty body's one instruction); wider: board_step_i64, not measured. */
static uint32_t run_step(int64_t c, int64_t l, int16_t *w1, int16_t *w2)
{
    uint32_t m, e;
    if (!fits32(c) || !fits32(l)) {
        board_step_i64(&vst, &vk, c, l, w1, w2);
        return 0xFFFFFFFFu;
    }
    SYSTICK_MEASURE(e, empty_step(&vst, &vk, (int32_t)c, (int32_t)l, w1, w2));
    SYSTICK_MEASURE(m, board_step(&vst, &vk, (int32_t)c, (int32_t)l, w1, w2));
    return m + 1u - e;
}

static void step(const uint8_t *p, vec_send_fn send)
{
    uint8_t d[VEC_OUT_LEN];
    uint32_t i = 0, insn;
    int16_t w1, w2;
    insn = run_step(get_i64(p), get_i64(p + 8), &w1, &w2);
    put(d, &i, (uint64_t)(uint16_t)w1, 2u);
    put(d, &i, (uint64_t)(uint16_t)w2, 2u);
    put(d, &i, (uint64_t)(uint32_t)vst.theta, 4u);
    put(d, &i, (uint64_t)(uint32_t)vst.v, 4u);
    put(d, &i, (uint64_t)(uint32_t)vst.th1, 4u);
    put(d, &i, (uint64_t)(uint32_t)vst.th2, 4u);
    put(d, &i, (uint64_t)vst.x_acc, 8u);
    put(d, &i, (uint64_t)vst.lag1.acc, 8u);
    put(d, &i, (uint64_t)vst.lag2.acc, 8u);
    put(d, &i, sat_sum(&vst), 4u);
    put(d, &i, insn, 4u);
    send(VEC_T_OUT, d, VEC_OUT_LEN);
}

int vec_on_frame(uint8_t type, const uint8_t *p, uint8_t len, vec_send_fn send)
{
    uint8_t *dst = (uint8_t *)&vk;
    uint32_t j;
    if (type == VEC_T_LOAD) {
        if (len < 2u || p[0] >= VEC_PAGES || (uint32_t)len - 1u != page_len(p[0])) {
            ack(-100, send);
            return 1;
        }
        for (j = 0; j + 1u < len; j++) {
            dst[VEC_PAGE * p[0] + j] = p[1u + j];
        }
        pages_seen = (uint8_t)(pages_seen | (1u << p[0]));
        loaded = 0;
        if (pages_seen == (1u << VEC_PAGES) - 1u) {
            pages_seen = 0;
            int32_t r = board_init(&vst, &vk);
            loaded = (uint8_t)(r == BOARD_OK);
            ack(r, send);
        }
        return 1;
    }
    if (type == VEC_T_STEP) {
        if (!loaded || len == 0u || len % 16u != 0u) {
            ack(-101, send);
            return 1;
        }
        for (j = 0; j < len; j += 16u) {
            step(p + j, send);
        }
        return 1;
    }
    return 0;
}
