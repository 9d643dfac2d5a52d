/* HMAC-SHA256 (RFC 2104) on our own SHA-256: two hashes of the key padded with 0x36 and
 * 0x5c, all state on the stack, so a datagram's MAC allocates nothing. Random bytes come
 * from the kernel (/dev/urandom), only when a session starts. */
#include "mac.h"

#include <fcntl.h>
#include <unistd.h>

#include "sha256.h"

bool k4_mac(const struct k4_key *key, const uint8_t *data, size_t len, uint8_t tag[K4_MAC_LEN])
{
    uint8_t pad[K4_SHA256_BLOCK] = {0};  /* a 32-byte key is shorter than a block: zero-filled */
    uint8_t inner_digest[K4_SHA256_LEN], full[K4_SHA256_LEN];
    struct k4_sha256 h;

    for (size_t i = 0; i < K4_KEY_LEN; i++)
        pad[i] = key->bytes[i];
    for (size_t i = 0; i < K4_SHA256_BLOCK; i++)
        pad[i] ^= 0x36;
    k4_sha256_init(&h);
    k4_sha256_update(&h, pad, sizeof pad);
    k4_sha256_update(&h, data, len);
    k4_sha256_final(&h, inner_digest);

    for (size_t i = 0; i < K4_SHA256_BLOCK; i++)
        pad[i] ^= 0x36 ^ 0x5c;
    k4_sha256_init(&h);
    k4_sha256_update(&h, pad, sizeof pad);
    k4_sha256_update(&h, inner_digest, sizeof inner_digest);
    k4_sha256_final(&h, full);

    for (size_t i = 0; i < K4_MAC_LEN; i++)
        tag[i] = full[i];
    return true;
}

bool k4_mac_valid(const struct k4_key *key, const uint8_t *data, size_t len, const uint8_t tag[K4_MAC_LEN])
{
    uint8_t expected[K4_MAC_LEN];
    uint8_t differ = 0;
    if (!k4_mac(key, data, len, expected))
        return false;
    for (size_t i = 0; i < K4_MAC_LEN; i++)  /* every byte, whatever the first mismatch: constant time */
        differ |= (uint8_t)(expected[i] ^ tag[i]);
    return differ == 0;
}

bool k4_random(uint8_t *out, size_t len)
{
    int fd = open("/dev/urandom", O_RDONLY);
    if (fd < 0)
        return false;
    size_t got = 0;
    while (got < len) {
        ssize_t n = read(fd, out + got, len - got);
        if (n <= 0)
            break;
        got += (size_t)n;
    }
    close(fd);
    return got == len;
}
