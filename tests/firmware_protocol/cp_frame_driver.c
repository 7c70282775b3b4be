/* Test driver for firmware_protocol/c/cp_frame.c: one command per stdin line, answers on stdout.
 *   K                      -> the CRC of "123456789" in hex
 *   E <seq> <id> <hex|->   -> the wire bytes of that frame in hex
 *   S <hex|->              -> "F <seq> <id> <payload hex|->" per frame found, then
 *                             "C <frames> <crc_errors> <cobs_errors> <oversize> <dropped_bytes>" (fresh receiver)
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cp_frame.h"

static size_t unhex(const char *s, uint8_t *out) {
    size_t n = 0;
    if (strcmp(s, "-") == 0) return 0;
    for (; s[0] && s[1]; s += 2) {
        unsigned v;
        sscanf(s, "%2x", &v);
        out[n++] = (uint8_t)v;
    }
    return n;
}

static void hex(const uint8_t *p, size_t n) {
    if (n == 0) fputs("-", stdout);
    for (size_t i = 0; i < n; i++) printf("%02x", p[i]);
}

int main(void) {
    static char line[1 << 20];
    static uint8_t bytes[1 << 19];
    while (fgets(line, sizeof line, stdin)) {
        line[strcspn(line, "\n")] = 0;
        char *cmd = strtok(line, " ");
        if (!cmd) continue;
        if (strcmp(cmd, "K") == 0) {
            printf("%08x\n", cp_crc32((const uint8_t *)"123456789", 9));
        } else if (strcmp(cmd, "E") == 0) {
            unsigned seq = (unsigned)atoi(strtok(NULL, " ")), id = (unsigned)atoi(strtok(NULL, " "));
            size_t n = unhex(strtok(NULL, " "), bytes);
            uint8_t wire[CP_MAX_WIRE];
            size_t w = cp_encode((uint8_t)seq, (uint8_t)id, bytes, (uint8_t)n, wire);
            hex(wire, w);
            putchar('\n');
        } else if (strcmp(cmd, "S") == 0) {
            size_t n = unhex(strtok(NULL, " "), bytes);
            cp_rx_t rx;
            cp_frame_t f;
            cp_rx_init(&rx);
            for (size_t i = 0; i < n; i++) {
                if (cp_rx_byte(&rx, bytes[i], &f)) {
                    printf("F %u %u ", f.seq, f.id);
                    hex(f.payload, f.len);
                    putchar('\n');
                }
            }
            printf("C %u %u %u %u %u\n", rx.frames, rx.crc_errors, rx.cobs_errors, rx.oversize, rx.dropped_bytes);
        }
        fflush(stdout);
    }
    return 0;
}
