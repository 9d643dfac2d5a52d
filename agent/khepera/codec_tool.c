/* agent-codec: the C codec driven line by line, for the tests (`make host-test`).
 *
 * Reads requests from stdin, one per line, and answers each with one line on stdout:
 *   decode TYPE KEYHEX DATAHEX  -> {"fields": {...}} (commands add "speed_units") or {"reject": "reason"}
 *   encode TYPE KEYHEX V1 V2 .. -> the datagram in hex; values in wire order (PROTOCOL.md)
 *   mac KEYHEX [DATAHEX]        -> the 16-byte MAC of the data in hex (any length; none: empty)
 *   bench N                     -> {"mac_command_ns": .., "mac_telemetry_ns": .., "verify_command_ns": ..}
 * and session.c's rules on one session kept by the tool (times in ms):
 *   session-init WATCHDOG_MS                 -> {"session": ..}
 *   session-handle KEYHEX NOW_MS DATAHEX     -> {"event": "command"|"hello"|"rejected", "state": {...}}
 *   session-expire NOW_MS                    -> {"tripped": 0|1, "state": {...}}
 *   session-telemetry [HOST_ID SEQ]          -> the next telemetry's fields (a HELLO reply with HOST_ID, SEQ)
 * TYPE is hello, command or telemetry. A request it cannot parse gets {"error": "..."}. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "keyfile.h"
#include "protocol.h"
#include "session.h"

#define MAX_VALUES 64

/* Hex text into out[0:*len] (at most `cap` bytes); false if it is not even-length hex that fits. */
static bool parse_hex(const char *text, uint8_t *out, size_t cap, size_t *len)
{
    size_t n = strlen(text);
    if (n % 2 != 0 || n / 2 > cap)
        return false;
    for (size_t i = 0; i < n / 2; i++) {
        unsigned v;
        if (sscanf(text + 2 * i, "%2x", &v) != 1)
            return false;
        out[i] = (uint8_t)v;
    }
    *len = n / 2;
    return true;
}

/* Print data as one line of hex. */
static void print_hex(const uint8_t *data, size_t len)
{
    for (size_t i = 0; i < len; i++)
        printf("%02x", data[i]);
    printf("\n");
}

/* Print `"name": [v...]` as a JSON member, with a separator unless `last`. */
static void print_ints(const char *name, const long long *v, int n, bool last)
{
    printf("\"%s\": [", name);
    for (int i = 0; i < n; i++)
        printf("%s%lld", i ? ", " : "", v[i]);
    printf("]%s", last ? "" : ", ");
}

/* Print a telemetry's fields as one JSON line ({"fields": ...}). */
static void print_telemetry(const struct k4_telemetry *t)
{
    const struct k4_sensors *s = &t->sensors;
    long long v[8];
    printf("{\"fields\": {\"host_id\": %llu, \"session\": %llu, \"seq\": %lu, \"ack_seq\": %lu, \"clock_ms\": %lu, "
           "\"flags\": %u, \"sensors\": {\"us_mask\": %u, \"battery_pct\": %u, ",
           (unsigned long long)t->host_id, (unsigned long long)t->session, (unsigned long)t->seq,
           (unsigned long)t->ack_seq, (unsigned long)t->clock_ms, t->flags, s->us_mask, s->battery_pct);
    for (int i = 0; i < 2; i++)
        v[i] = s->encoders[i];
    print_ints("encoders", v, 2, false);
    for (int i = 0; i < 2; i++)
        v[i] = s->speed[i];
    print_ints("speed", v, 2, false);
    for (int i = 0; i < 2; i++)
        v[i] = s->set_speed[i];
    print_ints("set_speed", v, 2, false);
    for (int i = 0; i < 8; i++)
        v[i] = s->ir[i];
    print_ints("ir", v, 8, false);
    for (int i = 0; i < 4; i++)
        v[i] = s->ground[i];
    print_ints("ground", v, 4, false);
    for (int i = 0; i < 5; i++)
        v[i] = s->ultrasound[i];
    print_ints("ultrasound", v, 5, false);
    printf("\"battery_current_ma\": %d, \"battery_temp_cc\": %d, \"battery_mv\": %u}, \"counters\": {",
           s->battery_current_ma, s->battery_temp_cc, s->battery_mv);
    for (int i = 0; i < K4_COUNTERS; i++)
        printf("%s\"%s\": %lu", i ? ", " : "", k4_counter_name((enum k4_counter)i), (unsigned long)t->counters[i]);
    printf("}}}\n");
}

/* Decode a datagram of `type` and print its fields, or {"reject": reason}. */
static void decode(const char *type, const struct k4_key *key, const uint8_t *data, size_t len)
{
    enum k4_counter reason = K4_MALFORMED;
    if (strcmp(type, "hello") == 0) {
        struct k4_hello h;
        if (k4_decode_hello(data, len, key, &h, &reason)) {
            printf("{\"fields\": {\"host_id\": %llu, \"seq\": %lu}}\n", (unsigned long long)h.host_id,
                   (unsigned long)h.seq);
            return;
        }
    } else if (strcmp(type, "command") == 0) {
        struct k4_command c;
        if (k4_decode_command(data, len, key, &c, &reason)) {
            long long leds[9];
            for (int i = 0; i < 9; i++)
                leds[i] = c.leds[i];
            printf("{\"fields\": {\"host_id\": %llu, \"session\": %llu, \"seq\": %lu, \"left_um_s\": %ld, "
                   "\"right_um_s\": %ld, ",
                   (unsigned long long)c.host_id, (unsigned long long)c.session, (unsigned long)c.seq,
                   (long)c.left_um_s, (long)c.right_um_s);
            print_ints("leds", leds, 9, false);
            printf("\"us_mask\": %u}, \"speed_units\": [%d, %d]}\n", c.us_mask, k4_speed_units(c.left_um_s),
                   k4_speed_units(c.right_um_s));
            return;
        }
    } else {
        struct k4_telemetry t;
        if (k4_decode_telemetry(data, len, key, &t, &reason)) {
            print_telemetry(&t);
            return;
        }
    }
    printf("{\"reject\": \"%s\"}\n", k4_counter_name(reason));
}

/* Encode from values in wire order; false if the count is wrong. */
static bool encode(const char *type, const struct k4_key *key, const long long *v, int n)
{
    uint8_t out[K4_MAX_SIZE];
    if (strcmp(type, "hello") == 0 && n == 2) {
        struct k4_hello h = {(uint64_t)v[0], (uint32_t)v[1]};
        k4_encode_hello(&h, key, out);
        print_hex(out, K4_HELLO_SIZE);
    } else if (strcmp(type, "command") == 0 && n == 15) {
        struct k4_command c = {(uint64_t)v[0], (uint64_t)v[1], (uint32_t)v[2], (int32_t)v[3], (int32_t)v[4],
                               {0}, (uint8_t)v[14]};
        for (int i = 0; i < 9; i++)
            c.leds[i] = (uint8_t)v[5 + i];
        k4_encode_command(&c, key, out);
        print_hex(out, K4_COMMAND_SIZE);
    } else if (strcmp(type, "telemetry") == 0 && n == 42) {
        struct k4_telemetry t;
        struct k4_sensors *s = &t.sensors;
        int at = 0;
        t.host_id = (uint64_t)v[at++];
        t.session = (uint64_t)v[at++];
        t.seq = (uint32_t)v[at++];
        t.ack_seq = (uint32_t)v[at++];
        t.clock_ms = (uint32_t)v[at++];
        t.flags = (uint16_t)v[at++];
        s->us_mask = (uint8_t)v[at++];
        s->battery_pct = (uint8_t)v[at++];
        for (int i = 0; i < 2; i++)
            s->encoders[i] = (int32_t)v[at++];
        for (int i = 0; i < 2; i++)
            s->speed[i] = (int16_t)v[at++];
        for (int i = 0; i < 2; i++)
            s->set_speed[i] = (int16_t)v[at++];
        for (int i = 0; i < 8; i++)
            s->ir[i] = (uint16_t)v[at++];
        for (int i = 0; i < 4; i++)
            s->ground[i] = (uint16_t)v[at++];
        for (int i = 0; i < 5; i++)
            s->ultrasound[i] = (int16_t)v[at++];
        s->battery_current_ma = (int16_t)v[at++];
        s->battery_temp_cc = (int16_t)v[at++];
        s->battery_mv = (uint16_t)v[at++];
        for (int i = 0; i < K4_COUNTERS; i++)
            t.counters[i] = (uint32_t)v[at++];
        k4_encode_telemetry(&t, key, out);
        print_hex(out, K4_TELEMETRY_SIZE);
    } else {
        return false;
    }
    return true;
}

/* Nanoseconds since t0 on CLOCK_MONOTONIC. */
static double ns_since(const struct timespec *t0)
{
    struct timespec t1;
    clock_gettime(CLOCK_MONOTONIC, &t1);
    return (double)(t1.tv_sec - t0->tv_sec) * 1e9 + (double)(t1.tv_nsec - t0->tv_nsec);
}

/* Nanoseconds per MAC over a command's and a telemetry's signed bytes, and per full
 * command decode (header checks + MAC verification). */
static void bench(long n)
{
    struct k4_key key = {{1}};
    uint8_t data[K4_MAX_SIZE] = {0}, tag[K4_MAC_LEN];
    struct k4_command c = {1, 2, 3, 4, 5, {0}, 0}, decoded;
    enum k4_counter reason;
    uint8_t command[K4_COMMAND_SIZE];
    k4_encode_command(&c, &key, command);
    struct timespec t0;
    double ns[3];
    size_t sizes[2] = {K4_COMMAND_SIZE - K4_MAC_LEN, K4_TELEMETRY_SIZE - K4_MAC_LEN};
    for (int k = 0; k < 2; k++) {
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (long i = 0; i < n; i++) {
            data[0] = (uint8_t)i;
            k4_mac(&key, data, sizes[k], tag);
        }
        ns[k] = ns_since(&t0) / (double)n;
    }
    clock_gettime(CLOCK_MONOTONIC, &t0);
    long ok = 0;
    for (long i = 0; i < n; i++)
        ok += k4_decode_command(command, sizeof command, &key, &decoded, &reason);
    ns[2] = ns_since(&t0) / (double)n;
    printf("{\"mac_command_ns\": %.0f, \"mac_telemetry_ns\": %.0f, \"verify_command_ns\": %.0f, \"ok\": %ld}\n",
           ns[0], ns[1], ns[2], ok);
}

static struct k4_session session; /* the one session the session-* requests work on */

/* Print the session's state as a JSON member ("state": {...}), without a newline. */
static void print_state(void)
{
    printf("\"state\": {\"session\": %llu, \"owner\": %llu, \"peer\": %llu, \"ack_seq\": %lu, "
           "\"watchdog_tripped\": %s, \"counters\": {",
           (unsigned long long)session.session, (unsigned long long)session.owner,
           (unsigned long long)session.peer, (unsigned long)session.ack_seq,
           session.watchdog_tripped ? "true" : "false");
    for (int i = 0; i < K4_COUNTERS; i++)
        printf("%s\"%s\": %lu", i ? ", " : "", k4_counter_name((enum k4_counter)i),
               (unsigned long)session.counters[i]);
    printf("}}");
}

/* The session requests; false if `words` is not one. */
static bool session_request(char **words, int n)
{
    static const char *const events[] = {"rejected", "command", "hello"};
    if (n == 2 && strcmp(words[0], "session-init") == 0) {
        k4_session_init(&session, (uint32_t)atol(words[1]));
        printf("{\"session\": %llu}\n", (unsigned long long)session.session);
    } else if ((n == 3 || n == 4) && strcmp(words[0], "session-handle") == 0) {
        struct k4_key key;
        uint8_t data[1024];
        size_t len = 0;
        if (!k4_parse_key(words[1], &key) || (n == 4 && !parse_hex(words[3], data, sizeof data, &len)))
            return false;
        struct k4_command command;
        struct k4_hello hello;
        enum k4_event event = k4_session_handle(&session, &key, data, len, strtoull(words[2], NULL, 10), &command, &hello);
        printf("{\"event\": \"%s\", ", events[event]);
        print_state();
        printf("}\n");
    } else if (n == 2 && strcmp(words[0], "session-expire") == 0) {
        int tripped = k4_session_expire(&session, strtoull(words[1], NULL, 10));
        printf("{\"tripped\": %d, ", tripped);
        print_state();
        printf("}\n");
    } else if ((n == 1 || n == 3) && strcmp(words[0], "session-telemetry") == 0) {
        struct k4_sensors sensors = {0};
        struct k4_hello hello = {n == 3 ? strtoull(words[1], NULL, 10) : 0, n == 3 ? (uint32_t)atol(words[2]) : 0};
        struct k4_telemetry t;
        k4_session_telemetry(&session, 0, &sensors, n == 3 ? &hello : NULL, 0, &t);
        printf("{\"host_id\": %llu, \"session\": %llu, \"seq\": %lu, \"ack_seq\": %lu, \"flags\": %u}\n",
               (unsigned long long)t.host_id, (unsigned long long)t.session, (unsigned long)t.seq,
               (unsigned long)t.ack_seq, t.flags);
    } else {
        return false;
    }
    return true;
}

int main(void)
{
    char line[4096];
    while (fgets(line, sizeof line, stdin) != NULL) {
        char *words[MAX_VALUES + 3];
        int n = 0;
        for (char *w = strtok(line, " \t\r\n"); w != NULL && n < MAX_VALUES + 3; w = strtok(NULL, " \t\r\n"))
            words[n++] = w;
        struct k4_key key;
        if (n >= 1 && strncmp(words[0], "session-", 8) == 0) {
            if (!session_request(words, n))
                printf("{\"error\": \"bad session request\"}\n");
        } else if (n == 2 && strcmp(words[0], "bench") == 0) {
            bench(atol(words[1]));
        } else if ((n == 2 || n == 3) && strcmp(words[0], "mac") == 0) {
            uint8_t data[1024], tag[K4_MAC_LEN];
            size_t len = 0;
            if (!k4_parse_key(words[1], &key) || (n == 3 && !parse_hex(words[2], data, sizeof data, &len))) {
                printf("{\"error\": \"bad key or hex\"}\n");
            } else {
                k4_mac(&key, data, len, tag);
                for (size_t i = 0; i < K4_MAC_LEN; i++)
                    printf("%02x", tag[i]);
                printf("\n");
            }
        } else if (n >= 3 && !k4_parse_key(words[2], &key)) {
            printf("{\"error\": \"bad key\"}\n");
        } else if ((n == 3 || n == 4) && strcmp(words[0], "decode") == 0) {
            uint8_t data[1024];
            size_t len = 0; /* no DATAHEX word: an empty datagram */
            if (n == 3 || parse_hex(words[3], data, sizeof data, &len))
                decode(words[1], &key, data, len);
            else
                printf("{\"error\": \"bad hex\"}\n");
        } else if (n >= 3 && strcmp(words[0], "encode") == 0) {
            long long values[MAX_VALUES];
            for (int i = 3; i < n; i++)
                values[i - 3] = strtoll(words[i], NULL, 0);
            /* u64 ids above 2^63 do not fit strtoll: parse them unsigned */
            for (int i = 3; i < n && i < 5; i++)
                values[i - 3] = (long long)strtoull(words[i], NULL, 0);
            if (!encode(words[1], &key, values, n - 3))
                printf("{\"error\": \"wrong number of values for %s\"}\n", words[1]);
        } else {
            printf("{\"error\": \"unknown request\"}\n");
        }
        fflush(stdout);
    }
    return 0;
}
