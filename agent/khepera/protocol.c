/* Byte layout of agent/PROTOCOL.md: explicit little-endian, independent of the CPU. */
#include "protocol.h"

static const uint8_t MAGIC[2] = {0x4B, 0x34}; /* "K4" */

/* Little-endian writer and reader over a fixed buffer; offsets follow PROTOCOL.md's tables.
 * Each put_uN appends v at *at, each get_uN reads the value at *at; both advance *at. */

/* Append one byte. */
static void put_u8(uint8_t *buf, size_t *at, uint8_t v) { buf[(*at)++] = v; }

/* Append v, low byte first. */
static void put_u16(uint8_t *buf, size_t *at, uint16_t v)
{
    put_u8(buf, at, (uint8_t)v);
    put_u8(buf, at, (uint8_t)(v >> 8));
}

/* Append v, low half first. */
static void put_u32(uint8_t *buf, size_t *at, uint32_t v)
{
    put_u16(buf, at, (uint16_t)v);
    put_u16(buf, at, (uint16_t)(v >> 16));
}

/* Append v, low half first. */
static void put_u64(uint8_t *buf, size_t *at, uint64_t v)
{
    put_u32(buf, at, (uint32_t)v);
    put_u32(buf, at, (uint32_t)(v >> 32));
}

/* Read one byte. */
static uint8_t get_u8(const uint8_t *buf, size_t *at) { return buf[(*at)++]; }

/* Read a little-endian u16. */
static uint16_t get_u16(const uint8_t *buf, size_t *at)
{
    uint16_t lo = get_u8(buf, at);
    return (uint16_t)(lo | (uint16_t)get_u8(buf, at) << 8);
}

/* Read a little-endian u32. */
static uint32_t get_u32(const uint8_t *buf, size_t *at)
{
    uint32_t lo = get_u16(buf, at);
    return lo | (uint32_t)get_u16(buf, at) << 16;
}

/* Read a little-endian u64. */
static uint64_t get_u64(const uint8_t *buf, size_t *at)
{
    uint64_t lo = get_u32(buf, at);
    return lo | (uint64_t)get_u32(buf, at) << 32;
}

/* Two's complement conversions without implementation-defined casts. */

/* The i16 whose bits are v. */
static int16_t as_i16(uint16_t v) { return v < 0x8000u ? (int16_t)v : (int16_t)(-(int32_t)(0x10000u - v)); }

/* The i32 whose bits are v. */
static int32_t as_i32(uint32_t v)
{
    return v < 0x80000000u ? (int32_t)v : (int32_t)(-(int64_t)(0x100000000ull - v));
}

/* Append the 4-byte header: magic "K4", version, type. */
static void put_header(uint8_t *buf, size_t *at, enum k4_type type)
{
    put_u8(buf, at, MAGIC[0]);
    put_u8(buf, at, MAGIC[1]);
    put_u8(buf, at, K4_VERSION);
    put_u8(buf, at, (uint8_t)type);
}

/* Append the MAC over buf[0:at]; `at` must be the datagram's size minus the MAC. */
static bool sign(uint8_t *buf, size_t at, const struct k4_key *key) { return k4_mac(key, buf, at, buf + at); }

bool k4_encode_hello(const struct k4_hello *msg, const struct k4_key *key, uint8_t out[K4_HELLO_SIZE])
{
    size_t at = 0;
    put_header(out, &at, K4_TYPE_HELLO);
    put_u64(out, &at, msg->host_id);
    put_u32(out, &at, msg->seq);
    return sign(out, at, key);
}

bool k4_encode_command(const struct k4_command *msg, const struct k4_key *key, uint8_t out[K4_COMMAND_SIZE])
{
    size_t at = 0;
    put_header(out, &at, K4_TYPE_COMMAND);
    put_u64(out, &at, msg->host_id);
    put_u64(out, &at, msg->session);
    put_u32(out, &at, msg->seq);
    put_u32(out, &at, (uint32_t)msg->left_um_s);
    put_u32(out, &at, (uint32_t)msg->right_um_s);
    for (int i = 0; i < 9; i++)
        put_u8(out, &at, msg->leds[i]);
    put_u8(out, &at, msg->us_mask);
    put_u16(out, &at, 0);
    return sign(out, at, key);
}

bool k4_encode_telemetry(const struct k4_telemetry *msg, const struct k4_key *key,
                         uint8_t out[K4_TELEMETRY_SIZE])
{
    const struct k4_sensors *s = &msg->sensors;
    size_t at = 0;
    put_header(out, &at, K4_TYPE_TELEMETRY);
    put_u64(out, &at, msg->host_id);
    put_u64(out, &at, msg->session);
    put_u32(out, &at, msg->seq);
    put_u32(out, &at, msg->ack_seq);
    put_u32(out, &at, msg->clock_ms);
    put_u16(out, &at, msg->flags);
    put_u8(out, &at, s->us_mask);
    put_u8(out, &at, s->battery_pct);
    for (int i = 0; i < 2; i++)
        put_u32(out, &at, (uint32_t)s->encoders[i]);
    for (int i = 0; i < 2; i++)
        put_u16(out, &at, (uint16_t)s->speed[i]);
    for (int i = 0; i < 2; i++)
        put_u16(out, &at, (uint16_t)s->set_speed[i]);
    for (int i = 0; i < 8; i++)
        put_u16(out, &at, s->ir[i]);
    for (int i = 0; i < 4; i++)
        put_u16(out, &at, s->ground[i]);
    for (int i = 0; i < 5; i++)
        put_u16(out, &at, (uint16_t)s->ultrasound[i]);
    put_u16(out, &at, (uint16_t)s->battery_current_ma);
    put_u16(out, &at, (uint16_t)s->battery_temp_cc);
    put_u16(out, &at, s->battery_mv);
    for (int i = 0; i < K4_COUNTERS; i++)
        put_u32(out, &at, msg->counters[i]);
    return sign(out, at, key);
}

int k4_datagram_type(const uint8_t *data, size_t len)
{
    if (len < 4 || data[0] != MAGIC[0] || data[1] != MAGIC[1] || data[2] != K4_VERSION)
        return 0;
    return data[3];
}

/* The checks every decoder makes, in PROTOCOL.md's order: header, size, then MAC. */
static bool verified(const uint8_t *data, size_t len, enum k4_type type, size_t size, const struct k4_key *key,
                     enum k4_counter *reason)
{
    if (k4_datagram_type(data, len) != (int)type || len != size) {
        *reason = K4_MALFORMED;
        return false;
    }
    if (!k4_mac_valid(key, data, size - K4_MAC_LEN, data + size - K4_MAC_LEN)) {
        *reason = K4_BAD_MAC;
        return false;
    }
    return true;
}

bool k4_decode_hello(const uint8_t *data, size_t len, const struct k4_key *key, struct k4_hello *out,
                     enum k4_counter *reason)
{
    if (!verified(data, len, K4_TYPE_HELLO, K4_HELLO_SIZE, key, reason))
        return false;
    size_t at = 4;
    out->host_id = get_u64(data, &at);
    out->seq = get_u32(data, &at);
    if (out->host_id == 0) {
        *reason = K4_MALFORMED;
        return false;
    }
    return true;
}

bool k4_decode_command(const uint8_t *data, size_t len, const struct k4_key *key, struct k4_command *out,
                       enum k4_counter *reason)
{
    if (!verified(data, len, K4_TYPE_COMMAND, K4_COMMAND_SIZE, key, reason))
        return false;
    size_t at = 4;
    out->host_id = get_u64(data, &at);
    out->session = get_u64(data, &at);
    out->seq = get_u32(data, &at);
    out->left_um_s = as_i32(get_u32(data, &at));
    out->right_um_s = as_i32(get_u32(data, &at));
    bool in_range = out->host_id != 0;
    for (int i = 0; i < 9; i++) {
        out->leds[i] = get_u8(data, &at);
        in_range = in_range && out->leds[i] <= K4_LED_MAX;
    }
    out->us_mask = get_u8(data, &at);
    uint16_t reserved = get_u16(data, &at);
    if (!in_range || (out->us_mask & ~K4_US_MASK_ALL) != 0 || reserved != 0) {
        *reason = K4_MALFORMED;
        return false;
    }
    return true;
}

bool k4_decode_telemetry(const uint8_t *data, size_t len, const struct k4_key *key, struct k4_telemetry *out,
                         enum k4_counter *reason)
{
    if (!verified(data, len, K4_TYPE_TELEMETRY, K4_TELEMETRY_SIZE, key, reason))
        return false;
    struct k4_sensors *s = &out->sensors;
    size_t at = 4;
    out->host_id = get_u64(data, &at);
    out->session = get_u64(data, &at);
    out->seq = get_u32(data, &at);
    out->ack_seq = get_u32(data, &at);
    out->clock_ms = get_u32(data, &at);
    out->flags = get_u16(data, &at);
    s->us_mask = get_u8(data, &at);
    s->battery_pct = get_u8(data, &at);
    for (int i = 0; i < 2; i++)
        s->encoders[i] = as_i32(get_u32(data, &at));
    for (int i = 0; i < 2; i++)
        s->speed[i] = as_i16(get_u16(data, &at));
    for (int i = 0; i < 2; i++)
        s->set_speed[i] = as_i16(get_u16(data, &at));
    for (int i = 0; i < 8; i++)
        s->ir[i] = get_u16(data, &at);
    for (int i = 0; i < 4; i++)
        s->ground[i] = get_u16(data, &at);
    for (int i = 0; i < 5; i++)
        s->ultrasound[i] = as_i16(get_u16(data, &at));
    s->battery_current_ma = as_i16(get_u16(data, &at));
    s->battery_temp_cc = as_i16(get_u16(data, &at));
    s->battery_mv = get_u16(data, &at);
    for (int i = 0; i < K4_COUNTERS; i++)
        out->counters[i] = get_u32(data, &at);
    return true;
}

int16_t k4_speed_units(int32_t um_s)
{
    int64_t magnitude = um_s < 0 ? -(int64_t)um_s : (int64_t)um_s;
    int64_t units = (2 * magnitude * 10 + 6781) / (2 * 6781);
    if (units > K4_MAX_SPEED_UNITS)
        units = K4_MAX_SPEED_UNITS;
    return (int16_t)(um_s < 0 ? -units : units);
}

const char *k4_counter_name(enum k4_counter counter)
{
    static const char *const names[K4_COUNTERS] = {
        "malformed", "bad_mac", "wrong_session", "replayed", "not_owner", "rate_limited", "accepted", "watchdog_trips",
    };
    return (unsigned)counter < K4_COUNTERS ? names[counter] : "unknown";
}
