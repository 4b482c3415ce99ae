/*
 * node.h - the board node of the bench in C99: hil/bench/board_node.py (BoardNode) on frames
 * that arrive over the serial link, for the PIL firmware.
 *
 * Frames in (link types of hil/serial/link.py): FEEDBACK -> step and COMMAND; SETPOINT -> the
 * 16-slot table indexed by tag; HOST_HEARTBEAT RUN / STOP transitions; MOTOR and
 * PLANT_HEARTBEAT are ignored (counted).  Every CAN payload is checked as hil.wire.protocol's
 * Receiver does (DLC, E2E profile 2 CRC-8H2F, alive counter stale / skipped, resync after
 * NODE_RESYNC_TICKS of silence), counted and dropped when bad.  Frames out: COMMAND each
 * step, one BOARD_STATUS page every NODE_STATUS_DIV steps, BOARD_HEARTBEAT every
 * NODE_HB_TICKS, and the final burst (all pages + heartbeat) at STOP.  The watchdog, the
 * sync mode (wait up to NODE_SYNC_TIMEOUT_TICKS for a late setpoint) and the status page
 * contents are those of BoardNode, documented there and in docs/faults.md.
 *
 * The constants (frame layout sizes, E2E data IDs, watchdog periods, mode) come from the
 * generated node_config.h (hil/serial/firmware.py, from the DBC and the parameters).
 * Time is a free-running tick count (uint64, NODE_TICK_HZ) passed in by the caller.
 */
#ifndef NODE_H
#define NODE_H

#include <stdint.h>

#include "board.h"

/** Receive counters (hil.wire.protocol.RxStats). */
typedef struct {
    uint32_t accepted, bad_dlc, bad_crc, stale, skipped, unknown_id, ignored;
} node_rx_stats_t;

/** Send one CAN payload as a link frame of type link_type. */
typedef void (*node_send_fn)(void *ctx, uint8_t link_type, const uint8_t *data, uint8_t len);

typedef struct {
    board_state_t st;
    const board_coeffs_t *k;
    node_send_fn send;
    void *ctx;
    int32_t slots[16];
    uint16_t slot_valid;        /* bit t: slots[t] holds a setpoint */
    int16_t last_tag;           /* -1: none */
    int16_t host_state;         /* -1: none heard */
    uint8_t state;              /* NODE_STATE_* */
    uint8_t status_page;
    uint8_t tx_ctr[3];          /* alive counters: COMMAND, STATUS, HEARTBEAT */
    uint8_t rx_have[3];         /* receiver: FEEDBACK, SETPOINT, HOST_HEARTBEAT */
    uint8_t rx_last[3];
    uint64_t rx_t[3];
    int32_t held;
    uint32_t missing_sp, late_sp, steps;
    uint8_t pend;               /* sync mode: a feedback waits for its setpoint */
    uint8_t pend_tag;
    int64_t pend_load;
    uint64_t pend_t;
    int16_t wd_tag;             /* watchdog: tag of the last valid feedback, -1 none */
    uint32_t wd_bad, wd_ok, wd_trips, wd_zero_cmds;
    uint64_t wd_t;
    uint64_t t_boot, t_hb;
    node_rx_stats_t rx;         /* this run's (since the last RUN edge) */
    node_rx_stats_t rx_life;    /* earlier runs and idle time (hil.bench.node rx_lifetime) */
    uint32_t step_ticks;        /* SysTick ticks of the last board_step (set by the caller's hook) */
} node_t;

/** Set up the node (state READY) with coefficients k; returns board_init's result. */
int32_t node_init(node_t *n, const board_coeffs_t *k, node_send_fn send, void *ctx, uint64_t now);

/** One link frame of type link_type with payload data[0..len) (a CAN data field). */
void node_on_frame(node_t *n, uint8_t link_type, const uint8_t *data, uint8_t len, uint64_t now);

/** Timers: sync timeout, wall-clock watchdog (free running), heartbeat.  Call often. */
void node_poll(node_t *n, uint64_t now);

/** All status pages and a heartbeat (end of a run). */
void node_final_burst(node_t *n, uint64_t now);

/** Hook around board_step, provided by the caller (the firmware measures instructions there). */
void node_step_hook(board_state_t *st, const board_coeffs_t *k, int64_t phi_c, int64_t phi_l,
                    int16_t *w1, int16_t *w2);

#endif /* NODE_H */
