/* Host-side helpers of the C link (native builds only: tests, fuzzers, host tools).
 * Not part of the firmware image. */
#include "link.h"

/** sizeof(link_rx_t), so that a host allocates the right size. */
size_t link_rx_size(void)
{
    return sizeof(link_rx_t);
}

/**
 * Feed data[0..n) to rx.  Every delivered frame is appended to out as
 * type, seq, ack, len, payload[len]; *used receives the bytes written.  Returns the frame
 * count, or -1 if out could not hold the next frame (the bytes before it were consumed).
 * A frame takes at least 7 wire bytes and at most 68 bytes of out, so cap >= 10 * n suffices.
 */
int link_rx_feed(link_rx_t *rx, const uint8_t *data, size_t n, uint8_t *out, size_t cap, size_t *used)
{
    link_frame_t f;
    size_t i, pos = 0;
    int count = 0;
    uint8_t k;
    for (i = 0; i < n; i++) {
        if (!link_rx_byte(rx, data[i], &f)) {
            continue;
        }
        if (cap - pos < (size_t)LINK_HEADER_LEN + f.len) {
            *used = pos;
            return -1;
        }
        out[pos++] = f.type;
        out[pos++] = f.seq;
        out[pos++] = f.ack;
        out[pos++] = f.len;
        for (k = 0; k < f.len; k++) {
            out[pos++] = f.payload[k];
        }
        count++;
    }
    *used = pos;
    return count;
}

/** The receiver's counters (for hosts that do not mirror link_rx_t). */
const link_stats_t *link_rx_stats(const link_rx_t *rx)
{
    return &rx->stats;
}
