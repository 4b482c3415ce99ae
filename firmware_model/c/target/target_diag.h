/*
 * target_diag.h - the firmware's diagnostics frame (link type DIAG 0x7E, board -> host).
 *
 * Payload: page:u8, then up to 15 uint32 little endian: the fields below in this order,
 * TARGET_DIAG_PER_PAGE per page.  This list is the one home of the layout: hil/serial/firmware.py
 * reads the names from this file.  Instruction counts are SysTick ticks converted with
 * -icount shift=10 (instructions = round(ticks * 40 / 1024), docs/pil.md); without -icount
 * they are host-time figures and the host labels them so.
 */
#ifndef TARGET_DIAG_H
#define TARGET_DIAG_H

#define TARGET_DIAG_PER_PAGE 15u
#define TARGET_DIAG_BIN_WIDTH 64u   /* step histogram: bins of 64 instructions, the last open */

#define TARGET_DIAG_FIELDS(X) \
    X(diag_version) X(steps_measured) X(step_insn_last) X(step_insn_min) X(step_insn_max) \
    X(step_hist0) X(step_hist1) X(step_hist2) X(step_hist3) X(step_hist4) X(step_hist5) \
    X(step_hist6) X(step_hist7) X(cycle_insn_last) X(cycle_insn_max) \
    X(link_frames) X(link_bytes) X(link_crc_errors) X(link_framing_errors) X(link_overflows) \
    X(link_resyncs) X(link_discarded_bytes) X(link_seq_gaps) X(link_frames_lost) X(link_hellos) \
    X(link_replays) X(link_unknown_type) X(link_bad_hello) X(link_tx_frames) X(uart_overruns) \
    X(rx_accepted) X(rx_bad_dlc) X(rx_bad_crc) X(rx_stale) X(rx_skipped) X(rx_unknown_id) \
    X(rx_ignored) X(wd_trips) X(wd_zero_cmds) X(node_steps) X(node_missing_sp) X(node_late_sp) \
    X(node_state) X(coeffs_status) X(uptime_ticks_lo)

#define TARGET_DIAG_VERSION 1u

#endif
