/* Serial link in C99: see link.h for the contract and docs/serial-link.md for the protocol. */
#include "link.h"

/* CRC-16/CCITT-FALSE table, MSB first: T[i] = CRC register after shifting i << 8 eight times. */
static const uint16_t crc16_table[256] = {
    0x0000, 0x1021, 0x2042, 0x3063, 0x4084, 0x50a5, 0x60c6, 0x70e7, 0x8108, 0x9129, 0xa14a, 0xb16b,
    0xc18c, 0xd1ad, 0xe1ce, 0xf1ef, 0x1231, 0x0210, 0x3273, 0x2252, 0x52b5, 0x4294, 0x72f7, 0x62d6,
    0x9339, 0x8318, 0xb37b, 0xa35a, 0xd3bd, 0xc39c, 0xf3ff, 0xe3de, 0x2462, 0x3443, 0x0420, 0x1401,
    0x64e6, 0x74c7, 0x44a4, 0x5485, 0xa56a, 0xb54b, 0x8528, 0x9509, 0xe5ee, 0xf5cf, 0xc5ac, 0xd58d,
    0x3653, 0x2672, 0x1611, 0x0630, 0x76d7, 0x66f6, 0x5695, 0x46b4, 0xb75b, 0xa77a, 0x9719, 0x8738,
    0xf7df, 0xe7fe, 0xd79d, 0xc7bc, 0x48c4, 0x58e5, 0x6886, 0x78a7, 0x0840, 0x1861, 0x2802, 0x3823,
    0xc9cc, 0xd9ed, 0xe98e, 0xf9af, 0x8948, 0x9969, 0xa90a, 0xb92b, 0x5af5, 0x4ad4, 0x7ab7, 0x6a96,
    0x1a71, 0x0a50, 0x3a33, 0x2a12, 0xdbfd, 0xcbdc, 0xfbbf, 0xeb9e, 0x9b79, 0x8b58, 0xbb3b, 0xab1a,
    0x6ca6, 0x7c87, 0x4ce4, 0x5cc5, 0x2c22, 0x3c03, 0x0c60, 0x1c41, 0xedae, 0xfd8f, 0xcdec, 0xddcd,
    0xad2a, 0xbd0b, 0x8d68, 0x9d49, 0x7e97, 0x6eb6, 0x5ed5, 0x4ef4, 0x3e13, 0x2e32, 0x1e51, 0x0e70,
    0xff9f, 0xefbe, 0xdfdd, 0xcffc, 0xbf1b, 0xaf3a, 0x9f59, 0x8f78, 0x9188, 0x81a9, 0xb1ca, 0xa1eb,
    0xd10c, 0xc12d, 0xf14e, 0xe16f, 0x1080, 0x00a1, 0x30c2, 0x20e3, 0x5004, 0x4025, 0x7046, 0x6067,
    0x83b9, 0x9398, 0xa3fb, 0xb3da, 0xc33d, 0xd31c, 0xe37f, 0xf35e, 0x02b1, 0x1290, 0x22f3, 0x32d2,
    0x4235, 0x5214, 0x6277, 0x7256, 0xb5ea, 0xa5cb, 0x95a8, 0x8589, 0xf56e, 0xe54f, 0xd52c, 0xc50d,
    0x34e2, 0x24c3, 0x14a0, 0x0481, 0x7466, 0x6447, 0x5424, 0x4405, 0xa7db, 0xb7fa, 0x8799, 0x97b8,
    0xe75f, 0xf77e, 0xc71d, 0xd73c, 0x26d3, 0x36f2, 0x0691, 0x16b0, 0x6657, 0x7676, 0x4615, 0x5634,
    0xd94c, 0xc96d, 0xf90e, 0xe92f, 0x99c8, 0x89e9, 0xb98a, 0xa9ab, 0x5844, 0x4865, 0x7806, 0x6827,
    0x18c0, 0x08e1, 0x3882, 0x28a3, 0xcb7d, 0xdb5c, 0xeb3f, 0xfb1e, 0x8bf9, 0x9bd8, 0xabbb, 0xbb9a,
    0x4a75, 0x5a54, 0x6a37, 0x7a16, 0x0af1, 0x1ad0, 0x2ab3, 0x3a92, 0xfd2e, 0xed0f, 0xdd6c, 0xcd4d,
    0xbdaa, 0xad8b, 0x9de8, 0x8dc9, 0x7c26, 0x6c07, 0x5c64, 0x4c45, 0x3ca2, 0x2c83, 0x1ce0, 0x0cc1,
    0xef1f, 0xff3e, 0xcf5d, 0xdf7c, 0xaf9b, 0xbfba, 0x8fd9, 0x9ff8, 0x6e17, 0x7e36, 0x4e55, 0x5e74,
    0x2e93, 0x3eb2, 0x0ed1, 0x1ef0
};

uint16_t link_crc16(const uint8_t *data, size_t n, uint16_t crc)
{
    size_t i;
    for (i = 0; i < n; i++) {
        crc = (uint16_t)((uint16_t)(crc << 8) ^ crc16_table[(uint8_t)((crc >> 8) ^ data[i])]);
    }
    return crc;
}

size_t link_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap)
{
    size_t out = 1, code_idx = 0, i;
    uint8_t code = 1;
    if (cap < 1u) {
        return 0;
    }
    for (i = 0; i < n; i++) {
        if (out >= cap) {
            return 0;
        }
        if (src[i] == 0u) {
            dst[code_idx] = code;
            code_idx = out;
            dst[out++] = 0;           /* placeholder for the next code */
            code = 1;
        } else {
            dst[out++] = src[i];
            code++;
            if (code == 0xFFu && i + 1u < n) {
                if (out >= cap) {
                    return 0;
                }
                dst[code_idx] = code;
                code_idx = out;
                dst[out++] = 0;
                code = 1;
            }
        }
    }
    dst[code_idx] = code;
    return out;
}

int link_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap)
{
    size_t i = 0, out = 0, j, end;
    if (n == 0u) {
        return -1;
    }
    while (i < n) {
        uint8_t code = src[i];
        if (code == 0u) {
            return -1;
        }
        end = i + code;
        if (end > n) {
            return -1;
        }
        for (j = i + 1u; j < end; j++) {
            if (src[j] == 0u || out >= cap) {
                return -1;
            }
            dst[out++] = src[j];
        }
        i = end;
        if (code != 0xFFu && i < n) {
            if (out >= cap) {
                return -1;
            }
            dst[out++] = 0;
        }
    }
    return (int)out;
}

void link_rx_init(link_rx_t *rx)
{
    size_t i;
    uint8_t *p = (uint8_t *)rx;
    for (i = 0; i < sizeof *rx; i++) {
        p[i] = 0;
    }
}

void link_rx_reset_sequence(link_rx_t *rx)
{
    rx->have_seq = 0;
    rx->last_was_hello = 0;
}

static void rx_resync(link_rx_t *rx, uint32_t n)
{
    rx->stats.resyncs++;
    rx->stats.discarded_bytes += n;
}

/* Sequence bookkeeping of a valid frame; returns 1 to deliver it, 0 for a replay. */
static int rx_track(link_rx_t *rx, uint8_t type, uint8_t seq)
{
    link_stats_t *st = &rx->stats;
    uint8_t d = (uint8_t)(seq - rx->last_seq);
    if (type == LINK_TYPE_HELLO) {
        if (rx->have_seq && rx->last_was_hello && d == 0u) {
            st->replays++;            /* the same HELLO twice */
            return 0;
        }
        st->hellos++;
    } else if (rx->have_seq) {
        if (d == 0u || d > 256u - LINK_REPLAY_WINDOW) {
            st->replays++;
            return 0;
        }
        if (d != 1u) {
            st->seq_gaps++;
            st->frames_lost += (uint32_t)d - 1u;
        }
    }
    st->frames++;
    rx->have_seq = 1;
    rx->last_seq = seq;
    rx->last_was_hello = (uint8_t)(type == LINK_TYPE_HELLO);
    return 1;
}

/* A complete block in rx->buf: decode, check, track.  Returns 1 if *out holds a frame. */
static int rx_block(link_rx_t *rx, link_frame_t *out)
{
    uint8_t raw[LINK_MAX_RAW];
    uint32_t blk = (uint32_t)rx->n + 1u;          /* the block and its delimiter */
    int n = link_cobs_decode(rx->buf, rx->n, raw, sizeof raw);
    uint8_t i, len;
    rx->n = 0;
    if (n < (int)(LINK_HEADER_LEN + LINK_CRC_LEN)) {
        rx->stats.framing_errors++;
        rx_resync(rx, blk);
        return 0;
    }
    if (link_crc16(raw, (size_t)n, 0xFFFFu) != 0u) {
        rx->stats.crc_errors++;
        rx_resync(rx, blk);
        return 0;
    }
    len = raw[3];
    if ((int)len != n - (int)(LINK_HEADER_LEN + LINK_CRC_LEN)) {
        rx->stats.framing_errors++;                 /* truncated or padded under a good CRC */
        rx_resync(rx, blk);
        return 0;
    }
    if (!rx_track(rx, raw[0], raw[1])) {
        return 0;
    }
    out->type = raw[0];
    out->seq = raw[1];
    out->ack = raw[2];
    out->len = len;
    for (i = 0; i < len; i++) {
        out->payload[i] = raw[LINK_HEADER_LEN + i];
    }
    return 1;
}

int link_rx_byte(link_rx_t *rx, uint8_t b, link_frame_t *out)
{
    rx->stats.bytes++;
    if (b != 0u) {
        if (rx->overflow) {
            rx->stats.discarded_bytes++;
        } else if (rx->n >= LINK_MAX_ENCODED) {
            rx->stats.overflows++;
            rx_resync(rx, (uint32_t)rx->n + 1u);
            rx->n = 0;
            rx->overflow = 1;
        } else {
            rx->buf[rx->n++] = b;
        }
        return 0;
    }
    if (rx->overflow) {
        rx->overflow = 0;
        return 0;
    }
    if (rx->n == 0u) {
        return 0;                                   /* idle fill between frames */
    }
    return rx_block(rx, out);
}

void link_tx_init(link_tx_t *tx)
{
    tx->seq = 0;
    tx->ack = 0;
    tx->frames = 0;
}

size_t link_tx_encode(link_tx_t *tx, uint8_t type, const uint8_t *payload, uint8_t len,
                      uint8_t *wire, size_t cap)
{
    uint8_t raw[LINK_MAX_RAW];
    uint16_t crc;
    size_t n, i;
    if (len > LINK_MAX_PAYLOAD || cap < 2u) {
        return 0;
    }
    raw[0] = type;
    raw[1] = tx->seq;
    raw[2] = tx->ack;
    raw[3] = len;
    for (i = 0; i < len; i++) {
        raw[LINK_HEADER_LEN + i] = payload[i];
    }
    n = LINK_HEADER_LEN + (size_t)len;
    crc = link_crc16(raw, n, 0xFFFFu);
    raw[n++] = (uint8_t)(crc >> 8);
    raw[n++] = (uint8_t)(crc & 0xFFu);
    wire[0] = 0;
    i = link_cobs_encode(raw, n, wire + 1, cap - 2u);
    if (i == 0u) {
        return 0;
    }
    wire[i + 1u] = 0;
    tx->seq = (uint8_t)(tx->seq + 1u);
    tx->frames++;
    return i + 2u;
}

size_t link_tx_hello(link_tx_t *tx, uint8_t role, uint8_t *wire, size_t cap)
{
    uint8_t p[2];
    p[0] = (uint8_t)LINK_VERSION;
    p[1] = role;
    return link_tx_encode(tx, LINK_TYPE_HELLO, p, 2u, wire, cap);
}
