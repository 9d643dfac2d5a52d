/* SHA-256 (FIPS 180-4) in plain C: the state lives in the caller's struct, nothing is
 * allocated, so the MAC of every datagram costs no heap in the control loop. */
#ifndef K4_SHA256_H
#define K4_SHA256_H

#include <stddef.h>
#include <stdint.h>

#define K4_SHA256_LEN 32
#define K4_SHA256_BLOCK 64

/* A hash in progress. Copyable: a copy goes on from the same point (HMAC's key pads). */
struct k4_sha256 {
    uint32_t state[8];
    uint64_t bytes;                  /* message bytes hashed so far */
    uint8_t block[K4_SHA256_BLOCK];  /* the partial block not yet compressed */
    size_t used;                     /* bytes of `block` in use */
};

/* Start a new hash in *h. */
void k4_sha256_init(struct k4_sha256 *h);

/* Hash `data[0:len]` after what *h has already hashed. */
void k4_sha256_update(struct k4_sha256 *h, const uint8_t *data, size_t len);

/* Finish *h and write its digest to `digest`; *h must be initialised again before reuse. */
void k4_sha256_final(struct k4_sha256 *h, uint8_t digest[K4_SHA256_LEN]);

#endif
