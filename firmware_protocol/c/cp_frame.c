/* coldpick MCU protocol: the framing layer (see cp_frame.h and PROTOCOL.md sections 2 and 3). */
#include "cp_frame.h"

uint32_t cp_crc32(const uint8_t *p, size_t n) {
    uint32_t crc = 0xFFFFFFFFu;
    while (n--) {
        crc ^= *p++;
        for (int k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & -(crc & 1u));
    }
    return crc ^ 0xFFFFFFFFu;
}

size_t cp_encode(uint8_t seq, uint8_t id, const uint8_t *payload, uint8_t len, uint8_t *out) {
    if (len > CP_MAX_PAYLOAD) return 0;
    uint8_t body[CP_MAX_BODY];
    size_t n = 0;
    body[n++] = len;
    body[n++] = seq;
    body[n++] = id;
    for (uint8_t i = 0; i < len; i++) body[n++] = payload[i];
    uint32_t crc = cp_crc32(body, n);
    for (int i = 0; i < 4; i++) body[n++] = (uint8_t)(crc >> (8 * i)); /* least significant byte first */
    /* COBS: each run of non-zero bytes is prefixed by (run length + 1); a body is far below 254 bytes. */
    size_t w = 0, code_at = w++;
    uint8_t code = 1;
    for (size_t i = 0; i < n; i++) {
        if (body[i] == 0) {
            out[code_at] = code;
            code_at = w++;
            code = 1;
        } else {
            out[w++] = body[i];
            code++;
        }
    }
    out[code_at] = code;
    out[w++] = 0x00;
    return w;
}

void cp_rx_init(cp_rx_t *rx) {
    *rx = (cp_rx_t){0};
}

/* COBS-decode src[0..n) into dst; returns the decoded length, or -1 if it is not valid COBS. */
static int cobs_decode(const uint8_t *src, size_t n, uint8_t *dst) {
    size_t i = 0, w = 0;
    while (i < n) {
        uint8_t code = src[i];
        if (code == 0 || i + code > n) return -1;
        for (size_t k = 1; k < code; k++) {
            if (src[i + k] == 0) return -1;
            dst[w++] = src[i + k];
        }
        i += code;
        if (code != 0xFF && i < n) dst[w++] = 0;
    }
    return (int)w;
}

bool cp_rx_byte(cp_rx_t *rx, uint8_t b, cp_frame_t *out) {
    if (b != 0x00) {
        if (rx->overflow) {
            rx->dropped_bytes++;
        } else if (rx->n == CP_MAX_ENCODED) { /* too long to be a frame: drop it all until the next 0x00 */
            rx->dropped_bytes += rx->n + 1u;
            rx->oversize++;
            rx->n = 0;
            rx->overflow = true;
        } else {
            rx->buf[rx->n++] = b;
        }
        return false;
    }
    if (rx->overflow) { /* the delimiter that ends an oversize run */
        rx->overflow = false;
        rx->dropped_bytes++;
        return false;
    }
    if (rx->n == 0) return false; /* filler between frames */
    uint8_t body[CP_MAX_ENCODED];
    int len = cobs_decode(rx->buf, rx->n, body);
    size_t chunk = rx->n;
    rx->n = 0;
    if (len < 0) {
        rx->cobs_errors++;
    } else if ((size_t)len < CP_HEADER_SIZE + CP_CRC_SIZE || body[0] > CP_MAX_PAYLOAD ||
               (size_t)len != CP_HEADER_SIZE + body[0] + CP_CRC_SIZE ||
               cp_crc32(body, (size_t)len - CP_CRC_SIZE) !=
                   ((uint32_t)body[len - 4] | (uint32_t)body[len - 3] << 8 | (uint32_t)body[len - 2] << 16 |
                    (uint32_t)body[len - 1] << 24)) {
        rx->crc_errors++;
    } else {
        out->len = body[0];
        out->seq = body[1];
        out->id = body[2];
        for (uint8_t i = 0; i < out->len; i++) out->payload[i] = body[CP_HEADER_SIZE + i];
        rx->frames++;
        return true;
    }
    rx->dropped_bytes += chunk + 1u;
    return false;
}
