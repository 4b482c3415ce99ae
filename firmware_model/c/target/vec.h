/*
 * vec.h - golden-vector service of the PIL firmware (`backlash-hil vectors --check FILE --serial URL`).
 *
 * Link-local frames (never on CAN):
 *   VEC_LOAD 0x70 host -> board: page:u8 + the page's bytes of a board_coeffs_t (the in-memory
 *                 layout of board.h, little endian) in pages of 40 bytes (the last one shorter);
 *                 when every page has arrived: board_init on it and a VEC_ACK.
 *   VEC_ACK  0x73 board -> host: status:i32 LE (board_init's result; -100: pages missing).
 *   VEC_STEP 0x71 host -> board: 1..4 steps of (phi_c:i64, phi_l:i64) LE; each is run with
 *                 board_step_i64 on the loaded block and answered with one VEC_OUT.
 *   VEC_OUT  0x72 board -> host: w1:i16 w2:i16 theta:i32 v:i32 th1:i32 th2:i32 x_acc:i64
 *                 acc1:i64 acc2:i64 sat:u32 (the sum of the 12 saturation counters) insn:u32
 *                 (instructions of the board_step call under -icount shift=10, entry to return;
 *                 0xFFFFFFFF for inputs beyond int32, run with board_step_i64), 52 bytes.
 * A VEC_STEP before a good VEC_LOAD is answered with VEC_ACK status -101.
 */
#ifndef VEC_H
#define VEC_H

#include <stdint.h>

#define VEC_T_LOAD 0x70u
#define VEC_T_STEP 0x71u
#define VEC_T_OUT 0x72u
#define VEC_T_ACK 0x73u
#define VEC_OUT_LEN 52u

typedef void (*vec_send_fn)(uint8_t type, const uint8_t *data, uint8_t len);

/** Handle one VEC_LOAD / VEC_STEP frame; returns 0 if the type is not a vector frame. */
int vec_on_frame(uint8_t type, const uint8_t *p, uint8_t len, vec_send_fn send);

#endif
