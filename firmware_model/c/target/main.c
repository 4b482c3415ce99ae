/*
 * main.c - the PIL firmware: the C board (board.c, unchanged) behind the C serial link on
 * UART0 of QEMU mps2-an386, with instruction counting per step (SysTick under -icount).
 *
 * Loop: drain UART bytes into the link receiver, hand each valid frame to the node
 * (node.c = BoardNode), run the node's timers, then sleep in wfi until the next byte or a
 * SysTick wrap.  Interrupts stay masked (PRIMASK): a pending interrupt only ends the wfi.
 */
#include <stdint.h>

#include "board.h"
#include "board_coeffs.h"
#include "link.h"
#include "node.h"
#include "node_config.h"
#include "target_diag.h"
#include "systick.h"
#include "uart.h"
#include "vec.h"

#define SCB_ICSR (*(volatile uint32_t *)0xE000ED04u)
#define ICSR_PENDSTSET (1u << 26)
#define ICSR_PENDSTCLR (1u << 25)

#define X_ENUM(n) D_##n,
enum { TARGET_DIAG_FIELDS(X_ENUM) D_COUNT };

static link_rx_t rx;
static link_tx_t txl;
static node_t node;
static uint32_t diag[D_COUNT];
static uint32_t last_cvr;
static uint64_t now_ticks;
static uint32_t unknown_type, bad_hello;

/* SysTick (processor clock) extended to 64 bit; called at least once per 100 ms wrap. */
static uint64_t now(void)
{
    uint32_t c = SYST_CVR;
    now_ticks += systick_delta(last_cvr, c);
    last_cvr = c;
    return now_ticks;
}

static void send(void *ctx, uint8_t type, const uint8_t *data, uint8_t len)
{
    uint8_t wire[LINK_MAX_WIRE];
    uint32_t n = (uint32_t)link_tx_encode(&txl, type, data, len, wire, sizeof wire);
    (void)ctx;
    uart_write(wire, n);
}

/* board_step with the instruction count of the call (barriers keep it inside the window). */
__attribute__((noipa)) void node_step_hook(board_state_t *st, const board_coeffs_t *k, int64_t phi_c,
                                           int64_t phi_l, int16_t *w1, int16_t *w2)
{
    uint32_t insn, bin;
    SYSTICK_MEASURE(insn, board_step_i64(st, k, phi_c, phi_l, w1, w2));
    diag[D_step_insn_last] = insn;
    if (diag[D_steps_measured] == 0u || insn < diag[D_step_insn_min]) {
        diag[D_step_insn_min] = insn;
    }
    if (insn > diag[D_step_insn_max]) {
        diag[D_step_insn_max] = insn;
    }
    bin = insn / TARGET_DIAG_BIN_WIDTH;
    diag[D_step_hist0 + (bin < 7u ? bin : 7u)]++;
    diag[D_steps_measured]++;
}

static void diag_fill(void)
{
    const link_stats_t *s = &rx.stats;
    diag[D_diag_version] = TARGET_DIAG_VERSION;
    diag[D_link_frames] = s->frames;
    diag[D_link_bytes] = s->bytes;
    diag[D_link_crc_errors] = s->crc_errors;
    diag[D_link_framing_errors] = s->framing_errors;
    diag[D_link_overflows] = s->overflows;
    diag[D_link_resyncs] = s->resyncs;
    diag[D_link_discarded_bytes] = s->discarded_bytes;
    diag[D_link_seq_gaps] = s->seq_gaps;
    diag[D_link_frames_lost] = s->frames_lost;
    diag[D_link_hellos] = s->hellos;
    diag[D_link_replays] = s->replays;
    diag[D_link_unknown_type] = unknown_type;
    diag[D_link_bad_hello] = bad_hello;
    diag[D_link_tx_frames] = txl.frames;
    diag[D_uart_overruns] = uart_overruns();
    diag[D_rx_accepted] = node.rx.accepted;
    diag[D_rx_bad_dlc] = node.rx.bad_dlc;
    diag[D_rx_bad_crc] = node.rx.bad_crc;
    diag[D_rx_stale] = node.rx.stale;
    diag[D_rx_skipped] = node.rx.skipped;
    diag[D_rx_unknown_id] = node.rx.unknown_id;
    diag[D_rx_ignored] = node.rx.ignored;
    diag[D_wd_trips] = node.wd_trips;
    diag[D_wd_zero_cmds] = node.wd_zero_cmds;
    diag[D_node_steps] = node.steps;
    diag[D_node_missing_sp] = node.missing_sp;
    diag[D_node_late_sp] = node.late_sp;
    diag[D_node_state] = node.state;
    diag[D_uptime_ticks_lo] = (uint32_t)(now_ticks & 0xFFFFFFFFu);
}

static void diag_send(void)
{
    uint8_t p[1u + 4u * TARGET_DIAG_PER_PAGE];
    uint32_t i = 0, page = 0, j;
    diag_fill();
    while (i < (uint32_t)D_COUNT) {
        uint8_t len = 1;
        p[0] = (uint8_t)page;
        for (j = 0; j < TARGET_DIAG_PER_PAGE && i < (uint32_t)D_COUNT; j++, i++) {
            p[len++] = (uint8_t)(diag[i] & 0xFFu);
            p[len++] = (uint8_t)((diag[i] >> 8) & 0xFFu);
            p[len++] = (uint8_t)((diag[i] >> 16) & 0xFFu);
            p[len++] = (uint8_t)(diag[i] >> 24);
        }
        send(0, NODE_T_DIAG, p, len);
        page++;
    }
}

static void vec_send(uint8_t type, const uint8_t *data, uint8_t len)
{
    send(0, type, data, len);
}

static void on_link_frame(const link_frame_t *f, uint64_t t)
{
    uint32_t cycle0 = SYST_CVR;
    uint8_t st0 = node.state;
    txl.ack = f->seq;
    if (f->type == LINK_TYPE_HELLO) {
        if (f->len < 1u || f->payload[0] != LINK_VERSION) {
            bad_hello++;
        }
        return;
    }
    if (vec_on_frame(f->type, f->payload, f->len, vec_send)) {
        return;                                   /* golden-vector service (vec.h) */
    }
    if (f->type == NODE_T_FEEDBACK || f->type == NODE_T_SETPOINT || f->type == NODE_T_MOTOR ||
        f->type == NODE_T_HOST_HB || f->type == NODE_T_PLANT_HB) {
        node_on_frame(&node, f->type, f->payload, f->len, t);
    } else {
        unknown_type++;
        return;
    }
    if (f->type == NODE_T_FEEDBACK) {
        uint32_t insn = ticks_to_insn(systick_delta(cycle0, SYST_CVR));
        diag[D_cycle_insn_last] = insn;
        if (insn > diag[D_cycle_insn_max]) {
            diag[D_cycle_insn_max] = insn;
        }
    }
    if (st0 != node.state && node.state == NODE_STATE_READY) {
        diag_send();                              /* end of a run: the figures follow the final burst */
    }
}

int main(void)
{
    link_frame_t f;
    uint8_t b, wire[LINK_MAX_WIRE];
    uint64_t t, t_diag;
    SYST_RVR = SYST_PERIOD - 1u;
    SYST_CVR = 0;
    SYST_CSR = 7u;                                /* processor clock, wrap pends SysTick (wakes wfi), enable */
    last_cvr = SYST_CVR;
    uart_init();
    link_rx_init(&rx);
    link_tx_init(&txl);
    diag[D_coeffs_status] = (uint32_t)node_init(&node, &board_coeffs, send, 0, now());
    uart_write(wire, (uint32_t)link_tx_hello(&txl, LINK_ROLE_BOARD, wire, sizeof wire));
    if (diag[D_coeffs_status] != (uint32_t)BOARD_OK) {
        for (;;) {                                /* refused coefficients: never step, say why */
            t_diag = now();
            diag_send();
            while (now() - t_diag < NODE_TICK_HZ) {
                while (uart_getc(&b)) {
                }
                if (SCB_ICSR & ICSR_PENDSTSET) {
                    SCB_ICSR = ICSR_PENDSTCLR;
                }
                uart_wait();
            }
        }
    }
    node_poll(&node, now());                      /* first heartbeat at boot */
    t_diag = now();
    for (;;) {
        while (uart_getc(&b)) {
            if (link_rx_byte(&rx, b, &f)) {
                on_link_frame(&f, now());
            }
        }
        t = now();
        node_poll(&node, t);
        if (t - t_diag >= NODE_TICK_HZ) {         /* diagnostics once a second */
            t_diag = t;
            diag_send();
        }
        if (SCB_ICSR & ICSR_PENDSTSET) {
            SCB_ICSR = ICSR_PENDSTCLR;
        }
        uart_wait();
    }
}
