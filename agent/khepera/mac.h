/* Datagram authentication: HMAC-SHA256 truncated to 16 bytes (agent/PROTOCOL.md, "MAC"),
 * on sha256.h: no library, no allocation. */
#ifndef K4_MAC_H
#define K4_MAC_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define K4_KEY_LEN 32
#define K4_MAC_LEN 16

/* A robot's 32-byte key. */
struct k4_key {
    uint8_t bytes[K4_KEY_LEN];
};

/* Write the MAC of `data[0:len]` under `key` to `tag`. Always true (kept for callers that check). */
bool k4_mac(const struct k4_key *key, const uint8_t *data, size_t len, uint8_t tag[K4_MAC_LEN]);

/* True if `tag` is the MAC of `data[0:len]` under `key` (compared in constant time). */
bool k4_mac_valid(const struct k4_key *key, const uint8_t *data, size_t len, const uint8_t tag[K4_MAC_LEN]);

/* Fill `out` with `len` bytes from the kernel's random generator. False on failure. */
bool k4_random(uint8_t *out, size_t len);

#endif
