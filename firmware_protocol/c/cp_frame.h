/* coldpick MCU protocol: the framing layer in portable C99 (PROTOCOL.md sections 2 and 3).
 *
 * No allocation, no I/O: feed received bytes to cp_rx_byte() one at a time (from the UART/USB
 * interrupt or a ring buffer) and handle each frame it completes; build replies with cp_encode().
 * The message table (section 5) is the firmware's own: this file knows only LEN, SEQ, ID and bytes.
 * Tested against golden_vectors.json and against the host's parser (tests/firmware_protocol/test_c_frame.py).
 */
#ifndef CP_FRAME_H
#define CP_FRAME_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define CP_MAX_PAYLOAD 64u
#define CP_HEADER_SIZE 3u /* LEN, SEQ, ID */
#define CP_CRC_SIZE 4u
#define CP_MAX_BODY (CP_HEADER_SIZE + CP_MAX_PAYLOAD + CP_CRC_SIZE) /* 71 */
#define CP_MAX_ENCODED (CP_MAX_BODY + 1u)                          /* 72: COBS adds one code byte */
#define CP_MAX_WIRE (CP_MAX_ENCODED + 1u)                          /* 73: with the 0x00 delimiter */

typedef struct {
    uint8_t seq;
    uint8_t id;
    uint8_t len;
    uint8_t payload[CP_MAX_PAYLOAD];
} cp_frame_t;

typedef struct {
    uint8_t buf[CP_MAX_ENCODED];
    uint8_t n;
    bool overflow;
    /* What the receiver threw away, as section 3 counts it. */
    uint32_t frames, crc_errors, cobs_errors, oversize, dropped_bytes;
} cp_rx_t;

/* CRC-32/ISO-HDLC: poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF; "123456789" -> 0xCBF43926. */
uint32_t cp_crc32(const uint8_t *p, size_t n);

/* Frame LEN SEQ ID PAYLOAD CRC as COBS + 0x00 into out (at least CP_MAX_WIRE bytes); returns the
 * number of bytes written, 0 if len > CP_MAX_PAYLOAD. */
size_t cp_encode(uint8_t seq, uint8_t id, const uint8_t *payload, uint8_t len, uint8_t *out);

void cp_rx_init(cp_rx_t *rx);

/* Consume one received byte. Returns true when it completed a CRC-valid frame, now in *out.
 * Never fails on line noise: bad chunks are counted and dropped, and the next 0x00 resyncs. */
bool cp_rx_byte(cp_rx_t *rx, uint8_t b, cp_frame_t *out);

#endif
