/* node.c - BoardNode (hil/bench/board_node.py) in C99 for the PIL firmware; see node.h. */
#include "node.h"

#include "node_config.h"

enum { RX_FB = 0, RX_SP = 1, RX_HH = 2 };
enum { TX_CMD = 0, TX_BS = 1, TX_BH = 2 };

static const uint8_t crc8_table[256] = NODE_CRC8_TABLE;
static const uint8_t rx_dlc[3] = { NODE_DLC_FEEDBACK, NODE_DLC_SETPOINT, NODE_DLC_HOST_HB };
static const uint8_t rx_did[3][16] = { NODE_DID_FEEDBACK, NODE_DID_SETPOINT, NODE_DID_HOST_HB };
static const uint8_t tx_did[3][16] = { NODE_DID_COMMAND, NODE_DID_STATUS, NODE_DID_HEARTBEAT };
static const uint8_t tx_type[3] = { NODE_T_COMMAND, NODE_T_STATUS, NODE_T_HEARTBEAT };
static const uint8_t tx_dlc[3] = { NODE_DLC_COMMAND, NODE_DLC_STATUS, NODE_DLC_HEARTBEAT };

static uint32_t uptime_s;           /* whole seconds since node_init (no 64-bit division) */
static uint64_t sec_mark;

/* E2E profile 2: CRC-8H2F (init 0xFF, final xor 0xFF) over bytes 1..n-1, then the data ID. */
static uint8_t e2e_crc(const uint8_t *d, uint8_t n, uint8_t data_id)
{
    uint8_t crc = 0xFFu, i;
    for (i = 1; i < n; i++) {
        crc = crc8_table[(uint8_t)(crc ^ d[i])];
    }
    return (uint8_t)(crc8_table[(uint8_t)(crc ^ data_id)] ^ 0xFFu);
}

static void put16(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
}

static uint16_t sat16(uint32_t v)
{
    return (uint16_t)(v < 0xFFFFu ? v : 0xFFFFu);
}

/* Finish frame d (bytes 2.. filled): counter | nibble << 4, CRC, send. */
static void tx(node_t *n, int which, uint8_t nibble, uint8_t *d)
{
    uint8_t c = n->tx_ctr[which];
    n->tx_ctr[which] = (uint8_t)((c + 1u) & 0xFu);
    d[1] = (uint8_t)(c | (uint8_t)((nibble & 0xFu) << 4));
    d[0] = e2e_crc(d, tx_dlc[which], tx_did[which][c]);
    n->send(n->ctx, tx_type[which], d, tx_dlc[which]);
}

static void heartbeat(node_t *n, uint64_t now, int force)
{
    uint8_t d[NODE_DLC_HEARTBEAT] = { 0 };
    if (!force && now - n->t_hb < NODE_HB_TICKS) {
        return;
    }
    n->t_hb = now;
    put16(d + 2, sat16(uptime_s));
    tx(n, TX_BH, n->state, d);
}

static void status(node_t *n, uint8_t page)
{
    uint8_t d[NODE_DLC_STATUS] = { 0 };
    const board_state_t *st = &n->st;
    const node_rx_stats_t *rx = &n->rx;
    if (page == 0u) {
        d[2] = (uint8_t)NODE_MODE;
        d[3] = n->state;
        put16(d + 4, sat16(st->sat_w1));
        put16(d + 6, sat16(st->sat_w2));
    } else if (page == 1u) {
        put16(d + 2, sat16(rx->bad_dlc));
        put16(d + 4, sat16(rx->bad_crc));
        put16(d + 6, sat16(rx->stale));
    } else if (page == 2u) {
        put16(d + 2, sat16(rx->skipped));
        put16(d + 4, sat16(rx->unknown_id));
        put16(d + 6, sat16(n->missing_sp));
    } else {
        put16(d + 2, sat16(n->late_sp));
        put16(d + 4, sat16(st->sat_x));
        put16(d + 6, n->steps & 0xFFFFu);
    }
    tx(n, TX_BS, page, d);
}

static void command(node_t *n, uint8_t tag, int16_t w1, int16_t w2, uint8_t flags)
{
    uint8_t d[NODE_DLC_COMMAND] = { 0 };
    put16(d + 2, (uint16_t)w1);
    put16(d + 4, (uint16_t)w2);
    d[6] = flags;
    tx(n, TX_CMD, tag, d);
}

void node_final_burst(node_t *n, uint64_t now)
{
    uint8_t p;
    for (p = 0; p < 4u; p++) {
        status(n, p);
    }
    heartbeat(n, now, 1);
}

static void wd_reset(node_t *n)
{
    n->wd_tag = -1;
    n->wd_t = 0;
    n->wd_bad = 0;
    n->wd_ok = 0;
}

int32_t node_init(node_t *n, const board_coeffs_t *k, node_send_fn send, void *ctx, uint64_t now)
{
    uint8_t *p = (uint8_t *)n;
    uint32_t i;
    for (i = 0; i < sizeof *n; i++) {
        p[i] = 0;
    }
    n->k = k;
    n->send = send;
    n->ctx = ctx;
    n->last_tag = -1;
    n->host_state = -1;
    n->state = NODE_STATE_READY;
    n->t_boot = now;
    n->t_hb = now - NODE_HB_TICKS;            /* the first node_poll sends a heartbeat */
    sec_mark = now;
    uptime_s = 0;
    wd_reset(n);
    return board_init(&n->st, k);
}

/* hil.wire.protocol.Receiver.feed for the three consumed messages; 1 = valid. */
static int rx_check(node_t *n, int idx, const uint8_t *d, uint8_t len, uint64_t now)
{
    uint8_t ctr, delta;
    if (len != rx_dlc[idx]) {
        n->rx.bad_dlc++;
        return 0;
    }
    ctr = (uint8_t)(d[1] & 0xFu);
    if (e2e_crc(d, len, rx_did[idx][ctr]) != d[0]) {
        n->rx.bad_crc++;
        return 0;
    }
    if (n->rx_have[idx] && now - n->rx_t[idx] <= NODE_RESYNC_TICKS) {
        delta = (uint8_t)((ctr - n->rx_last[idx]) & 0xFu);
        if (delta == 0u) {
            n->rx.stale++;
            return 0;
        }
        if (delta != 1u) {
            n->rx.skipped++;
            n->rx_last[idx] = ctr;
            n->rx_t[idx] = now;
            return 0;
        }
    }
    n->rx_have[idx] = 1;
    n->rx_last[idx] = ctr;
    n->rx_t[idx] = now;
    n->rx.accepted++;
    return 1;
}

static void step(node_t *n, uint8_t tag, int have_sp, int32_t phi_c, int64_t load)
{
    board_state_t *st = &n->st;
    uint32_t s1 = st->sat_w1, s2 = st->sat_w2;
    int16_t w1, w2;
    uint8_t flags;
    if (!have_sp) {
        n->missing_sp++;
        phi_c = n->held;
    } else {
        n->held = phi_c;
    }
    node_step_hook(st, n->k, (int64_t)phi_c, load, &w1, &w2);
    flags = (uint8_t)((have_sp ? 0u : NODE_CMD_FLAG_SP_HELD) | (st->sat_w1 != s1 ? NODE_CMD_FLAG_SAT_W1 : 0u) |
                      (st->sat_w2 != s2 ? NODE_CMD_FLAG_SAT_W2 : 0u));
    command(n, tag, w1, w2, flags);
    n->last_tag = (int16_t)tag;
    n->steps++;
    if (n->steps % NODE_STATUS_DIV == 0u) {
        status(n, n->status_page);
        n->status_page = (uint8_t)((n->status_page + 1u) % 4u);
    }
}

static void wd_trip(node_t *n, uint64_t now)
{
    n->state = NODE_STATE_FAULT;
    n->wd_trips++;
    n->wd_ok = 0;
    n->pend = 0;
    heartbeat(n, now, 1);
}

/* Watchdog bookkeeping of a valid feedback; 1 if the board is (still) in FAULT. */
static int wd_feedback(node_t *n, uint8_t tag, uint64_t now)
{
    int ok_run;
    if (n->wd_tag >= 0) {
        int32_t missed = (int32_t)((uint8_t)(tag - (uint8_t)n->wd_tag) & 0xFu) - 1;
        if ((int32_t)n->wd_bad > missed) {
            missed = (int32_t)n->wd_bad;
        }
        if (n->state == NODE_STATE_RUN && missed >= (int32_t)NODE_WD_PERIODS) {
            wd_trip(n, now);
        }
    }
    ok_run = n->wd_tag >= 0 && ((uint8_t)(tag - (uint8_t)n->wd_tag) & 0xFu) == 1u && n->wd_bad == 0u;
    n->wd_tag = (int16_t)tag;
    n->wd_t = now;
    n->wd_bad = 0;
    if (n->state != NODE_STATE_FAULT) {
        return 0;
    }
    n->wd_ok = (ok_run || n->wd_ok == 0u) ? n->wd_ok + 1u : 1u;
    if (n->wd_ok >= NODE_WD_RECOVER) {
        n->state = NODE_STATE_RUN;            /* resume: the controller state was frozen */
        heartbeat(n, now, 1);
        return 0;
    }
    return 1;
}

/* The cycles skipped since the last answered feedback: their setpoints are dead.  Also on the
 * watchdog's path: a setpoint left in its slot across a trip would otherwise be taken, 16 cycles
 * later, for the cycle with the same tag (hil/bench/board_node.py _forget_skipped). */
static void forget_skipped(node_t *n, uint8_t tag)
{
    uint8_t j, gap;
    if (n->last_tag >= 0) {
        gap = (uint8_t)((tag - (uint8_t)n->last_tag) & 0xFu);
        for (j = 1; j < gap; j++) {
            n->slot_valid = (uint16_t)(n->slot_valid & ~(1u << ((uint8_t)(n->last_tag + j) & 0xFu)));
        }
    }
}

static void on_feedback(node_t *n, uint8_t tag, int64_t load, uint64_t now)
{
    if (NODE_WD_PERIODS && wd_feedback(n, tag, now)) {
        forget_skipped(n, tag);
        n->slot_valid = (uint16_t)(n->slot_valid & ~(1u << tag));
        command(n, tag, 0, 0, NODE_CMD_FLAG_WATCHDOG);
        n->last_tag = (int16_t)tag;
        n->wd_zero_cmds++;
        return;
    }
    if (n->pend) {                            /* the previous cycle never got its setpoint */
        n->pend = 0;
        step(n, n->pend_tag, 0, 0, n->pend_load);
    }
    forget_skipped(n, tag);
    if (n->slot_valid & (1u << tag)) {
        n->slot_valid = (uint16_t)(n->slot_valid & ~(1u << tag));
        step(n, tag, 1, n->slots[tag], load);
    } else if (NODE_SYNC) {
        n->last_tag = (int16_t)tag;
        n->pend = 1;
        n->pend_tag = tag;
        n->pend_load = load;
        n->pend_t = now;
    } else {
        step(n, tag, 0, 0, load);
    }
}

static void on_setpoint(node_t *n, uint8_t tag, int32_t phi_c)
{
    uint8_t d;
    if (n->pend && n->pend_tag == tag) {
        n->pend = 0;
        step(n, tag, 1, phi_c, n->pend_load);
        return;
    }
    if (n->last_tag >= 0) {
        d = (uint8_t)((tag - (uint8_t)n->last_tag) & 0xFu);
        if (d == 0u || d >= 8u) {             /* tag_ahead <= 0: its cycle was stepped already */
            n->late_sp++;
            return;
        }
    }
    n->slots[tag] = phi_c;
    n->slot_valid = (uint16_t)(n->slot_valid | (1u << tag));
}

static void fold_rx(node_rx_stats_t *life, node_rx_stats_t *cur)
{
    life->accepted += cur->accepted;
    life->bad_dlc += cur->bad_dlc;
    life->bad_crc += cur->bad_crc;
    life->stale += cur->stale;
    life->skipped += cur->skipped;
    life->unknown_id += cur->unknown_id;
    life->ignored += cur->ignored;
    cur->accepted = cur->bad_dlc = cur->bad_crc = cur->stale = cur->skipped = cur->unknown_id = cur->ignored = 0;
}

static void on_host(node_t *n, uint8_t state, uint64_t now)
{
    int16_t prev = n->host_state;
    n->host_state = (int16_t)state;
    if (state == NODE_STATE_RUN && prev != NODE_STATE_RUN) {
        fold_rx(&n->rx_life, &n->rx);             /* per-run receive counters, lifetime kept apart */
        board_reset(&n->st);
        n->held = 0;
        n->missing_sp = n->late_sp = n->steps = 0;
        n->last_tag = -1;
        n->pend = 0;
        wd_reset(n);
        n->wd_trips = n->wd_zero_cmds = 0;
        n->state = NODE_STATE_RUN;
        heartbeat(n, now, 1);
    } else if (state == NODE_STATE_STOP && prev != NODE_STATE_STOP) {
        n->slot_valid = 0;
        n->last_tag = -1;
        n->pend = 0;
        wd_reset(n);
        if (n->state == NODE_STATE_RUN || n->state == NODE_STATE_FAULT) {
            n->state = NODE_STATE_STOP;
            node_final_burst(n, now);
        }
        n->state = NODE_STATE_READY;
    }
}

static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

void node_on_frame(node_t *n, uint8_t link_type, const uint8_t *data, uint8_t len, uint64_t now)
{
    int idx;
    uint32_t u;
    if (link_type == NODE_T_FEEDBACK) {
        idx = RX_FB;
    } else if (link_type == NODE_T_SETPOINT) {
        idx = RX_SP;
    } else if (link_type == NODE_T_HOST_HB) {
        idx = RX_HH;
    } else {
        n->rx.ignored++;                      /* MOTOR, PLANT_HEARTBEAT: valid, not consumed */
        return;
    }
    if (!rx_check(n, idx, data, len, now)) {
        /* a rejected feedback is a period without valid feedback only if it carries the tag of the
         * next period (the plant's own frame, damaged): replays, duplicates and junk do not count */
        if (idx == RX_FB && NODE_WD_PERIODS && n->wd_tag >= 0 && len >= 2u &&
            (uint8_t)(data[1] >> 4) == (uint8_t)(((uint32_t)n->wd_tag + 1u + n->wd_bad) & 0xFu)) {
            n->wd_bad++;
            n->wd_ok = 0;
            if (n->state == NODE_STATE_RUN && n->wd_bad >= NODE_WD_PERIODS) {
                wd_trip(n, now);
            }
        }
        return;
    }
    if (idx == RX_FB) {
        on_feedback(n, (uint8_t)(data[1] >> 4), (int64_t)get32(data + 2), now);
    } else if (idx == RX_SP) {
        u = get32(data + 2);
        /* two's complement reinterpretation without an implementation-defined conversion */
        on_setpoint(n, (uint8_t)(data[1] >> 4),
                    u <= 0x7FFFFFFFu ? (int32_t)u : (int32_t)(u - 0x80000000u) - 0x7FFFFFFF - 1);
    } else {
        on_host(n, (uint8_t)(data[1] >> 4), now);
    }
}

void node_poll(node_t *n, uint64_t now)
{
    while (now - sec_mark >= NODE_TICK_HZ) {
        sec_mark += NODE_TICK_HZ;
        uptime_s++;
    }
    if (n->pend && now - n->pend_t > NODE_SYNC_TIMEOUT_TICKS) {
        n->pend = 0;
        step(n, n->pend_tag, 0, 0, n->pend_load);
    }
    if (!NODE_SYNC && NODE_WD_PERIODS && n->state == NODE_STATE_RUN && n->wd_tag >= 0 &&
        now - n->wd_t > (uint64_t)NODE_WD_PERIODS * NODE_TS_TICKS) {
        wd_trip(n, now);
    }
    heartbeat(n, now, 0);
}
