/*
 * Serial link of the bench, in C99 (freestanding): COBS framing, CRC-16/CCITT-FALSE,
 * seq/ack numbering, HELLO, and a hardened byte-at-a-time receiver.
 *
 * Byte-compatible with hil/serial/link.py (link version 2); the protocol, its decisions and
 * the fuzz results are in docs/serial-link.md, this file only restates the wire format:
 *
 *   wire  = 0x00 | COBS(raw) | 0x00
 *   raw   = type:u8 | seq:u8 | ack:u8 | len:u8 | payload[len] | crc:u16 big endian
 *   crc   = CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0)
 *           over type..payload; the receiver runs it over raw and expects residue 0.
 *
 * The receiver drops and counts (never delivers) a block that is not valid COBS, is shorter
 * than header + CRC, longer than LINK_MAX_ENCODED bytes (overflow), fails the CRC, or whose
 * len field disagrees with the decoded length; and a frame whose seq repeats one of the last
 * LINK_REPLAY_WINDOW sequence numbers (replay).  No input can write outside its buffers: the
 * block buffer is bounded by LINK_MAX_ENCODED and the decoder by LINK_MAX_RAW.
 *
 * Only <stdint.h> and <stddef.h>; no libc call, no allocation, no recursion.
 */
#ifndef LINK_H
#define LINK_H

#include <stddef.h>
#include <stdint.h>

#define LINK_VERSION        2u
#define LINK_HEADER_LEN     4u      /* type, seq, ack, len */
#define LINK_CRC_LEN        2u
#define LINK_MAX_PAYLOAD    64u
#define LINK_MAX_RAW        (LINK_HEADER_LEN + LINK_MAX_PAYLOAD + LINK_CRC_LEN)   /* 70 */
#define LINK_MAX_ENCODED    (LINK_MAX_RAW + 1u)    /* COBS worst case for <= 254 bytes */
#define LINK_MAX_WIRE       (LINK_MAX_ENCODED + 2u) /* plus both delimiters */
#define LINK_REPLAY_WINDOW  32u     /* seq equal to one of the last 32 accepted: replay */

#define LINK_TYPE_HELLO     0x7Fu
#define LINK_ROLE_HOST      0x48u   /* 'H' */
#define LINK_ROLE_BOARD     0x42u   /* 'B' */

/** One decoded frame. */
typedef struct {
    uint8_t type;
    uint8_t seq;
    uint8_t ack;
    uint8_t len;
    uint8_t payload[LINK_MAX_PAYLOAD];
} link_frame_t;

/** Receive counters; the same names and meaning as hil.serial.link.LinkStats (monotonic). */
typedef struct {
    uint32_t frames;            /* valid frames delivered */
    uint32_t bytes;             /* bytes fed in */
    uint32_t crc_errors;        /* COBS-valid blocks whose CRC-16 failed */
    uint32_t framing_errors;    /* invalid COBS, too short, len field mismatch */
    uint32_t overflows;         /* blocks longer than LINK_MAX_ENCODED */
    uint32_t resyncs;           /* bad blocks thrown away */
    uint32_t discarded_bytes;   /* bytes thrown away by resyncs */
    uint32_t seq_gaps;          /* frames whose seq was not last + 1 */
    uint32_t frames_lost;       /* sum of the gaps */
    uint32_t hellos;            /* HELLO frames accepted */
    uint32_t replays;           /* valid frames dropped as replays (seq seen recently) */
} link_stats_t;

/** Receiver state (init with link_rx_init). */
typedef struct {
    uint8_t buf[LINK_MAX_ENCODED];
    uint8_t n;                  /* bytes in buf */
    uint8_t overflow;           /* discarding up to the next 0x00 */
    uint8_t have_seq;           /* last_seq is valid */
    uint8_t last_seq;
    uint8_t last_was_hello;
    link_stats_t stats;
} link_rx_t;

/** Transmitter state: next seq, and the ack stamped into every frame. */
typedef struct {
    uint8_t seq;
    uint8_t ack;
    uint32_t frames;
} link_tx_t;

/** CRC-16/CCITT-FALSE of data[0..n), continuing from crc (start with 0xFFFF). */
uint16_t link_crc16(const uint8_t *data, size_t n, uint16_t crc);

/** COBS-encode src[0..n) (n <= 254) into dst (capacity cap); returns the length, 0 if cap is short. */
size_t link_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap);

/** COBS-decode src[0..n) into dst (capacity cap); returns the length, or -1 if invalid or cap is short. */
int link_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap);

void link_rx_init(link_rx_t *rx);
/** Forget the sequence number (the next frame starts a new count). */
void link_rx_reset_sequence(link_rx_t *rx);

/**
 * Feed one byte.  Returns 1 when it completes a valid frame (written to *out), else 0.
 * Bad input is counted in rx->stats and dropped; decoding resumes after the next 0x00.
 */
int link_rx_byte(link_rx_t *rx, uint8_t b, link_frame_t *out);

void link_tx_init(link_tx_t *tx);

/**
 * Frame one message: wire = 0x00 COBS(type seq ack len payload crc) 0x00 into wire (capacity
 * cap >= LINK_MAX_WIRE suffices).  Advances tx->seq.  Returns the wire length, 0 if len >
 * LINK_MAX_PAYLOAD or cap is short (nothing sent, seq unchanged).
 */
size_t link_tx_encode(link_tx_t *tx, uint8_t type, const uint8_t *payload, uint8_t len,
                      uint8_t *wire, size_t cap);

/** A HELLO frame (payload: LINK_VERSION, role) into wire; see link_tx_encode. */
size_t link_tx_hello(link_tx_t *tx, uint8_t role, uint8_t *wire, size_t cap);

#endif /* LINK_H */
