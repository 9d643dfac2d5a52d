#include "session.h"

#include <string.h>

/* A random non-zero nonce (0 means "none" on the wire). */
static bool draw_nonce(uint64_t *out)
{
    uint8_t bytes[8];
    do {
        if (!k4_random(bytes, sizeof bytes))
            return false;
        *out = 0;
        for (int i = 0; i < 8; i++)
            *out = *out << 8 | bytes[i];
    } while (*out == 0);
    return true;
}

bool k4_session_init(struct k4_session *s, uint32_t watchdog_ms)
{
    memset(s, 0, sizeof *s);
    s->watchdog_ms = watchdog_ms;
    return draw_nonce(&s->session);
}

/* Count a refusal under `reason` and say so. */
static enum k4_event reject(struct k4_session *s, enum k4_counter reason)
{
    s->counters[reason]++;
    return K4_EVENT_REJECTED;
}

enum k4_event k4_session_handle(struct k4_session *s, const struct k4_key *key, const uint8_t *data, size_t len,
                                uint64_t now_ms, struct k4_command *command, struct k4_hello *hello)
{
    enum k4_counter reason = K4_MALFORMED;
    switch (k4_datagram_type(data, len)) {
    case K4_TYPE_HELLO:
        if (!k4_decode_hello(data, len, key, hello, &reason))
            return reject(s, reason);
        if (s->replied_to_hello && now_ms - s->last_hello_reply_ms < K4_HELLO_REPLY_INTERVAL_MS)
            return reject(s, K4_RATE_LIMITED);
        s->replied_to_hello = true;
        s->last_hello_reply_ms = now_ms;
        return K4_EVENT_HELLO;
    case K4_TYPE_COMMAND:
        if (!k4_decode_command(data, len, key, command, &reason))
            return reject(s, reason);
        if (command->session != s->session)
            return reject(s, K4_WRONG_SESSION);
        if (s->owner != 0 && s->owner != command->host_id)
            return reject(s, K4_NOT_OWNER);
        if (command->seq <= s->ack_seq)
            return reject(s, K4_REPLAYED);
        s->owner = s->peer = command->host_id;
        s->ack_seq = command->seq;
        s->watchdog_tripped = false;
        s->last_command_ms = now_ms;
        s->counters[K4_ACCEPTED]++;
        return K4_EVENT_COMMAND;
    default: /* bad header, unknown type, or telemetry sent to the robot */
        return reject(s, K4_MALFORMED);
    }
}

int k4_session_expire(struct k4_session *s, uint64_t now_ms)
{
    if (s->owner == 0 || now_ms - s->last_command_ms < s->watchdog_ms)
        return 0;
    s->owner = 0;
    s->ack_seq = 0;
    s->watchdog_tripped = true;
    s->counters[K4_WATCHDOG_TRIPS]++;
    return draw_nonce(&s->session) ? 1 : -1;
}

int64_t k4_session_ms_to_deadline(const struct k4_session *s, uint64_t now_ms)
{
    if (s->owner == 0)
        return -1;
    int64_t left = (int64_t)(s->last_command_ms + s->watchdog_ms) - (int64_t)now_ms;
    return left > 0 ? left : 0;
}

void k4_session_telemetry(struct k4_session *s, uint32_t clock_ms, const struct k4_sensors *sensors,
                          const struct k4_hello *hello, uint16_t extra_flags, struct k4_telemetry *out)
{
    uint16_t flags = extra_flags;
    if (s->owner != 0)
        flags |= K4_FLAG_OWNED;
    if (s->watchdog_tripped)
        flags |= K4_FLAG_WATCHDOG_TRIPPED;
    if (hello == NULL) {
        out->host_id = s->peer;
        out->ack_seq = s->ack_seq;
    } else {
        out->host_id = hello->host_id;
        out->ack_seq = hello->seq;
        flags |= K4_FLAG_HELLO_REPLY;
        if (s->owner != 0 && s->owner != hello->host_id)
            flags |= K4_FLAG_OWNED_BY_OTHER;
    }
    out->session = s->session;
    out->seq = ++s->telemetry_seq;
    out->clock_ms = clock_ms;
    out->flags = flags;
    out->sensors = *sensors;
    memcpy(out->counters, s->counters, sizeof out->counters);
}
