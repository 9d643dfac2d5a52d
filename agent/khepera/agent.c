/* swarmrt-agent: the on-robot end of agent/PROTOCOL.md.
 *
 * One thread, one UDP socket, one loop: wait (ppoll) for a datagram, the next telemetry
 * time or the watchdog deadline, whichever is first. Commands drive the wheels only
 * through session.c's rules; the wheels stop when the owner is silent for the watchdog
 * time (judged on every wake-up and before each datagram is handled, so commands that
 * waited out a stall of the agent cannot keep the wheels going), on SIGTERM/SIGINT,
 * and on any fatal error (robot I/O, ppoll, no new session nonce). No allocation after
 * start-up. Exit status: 0 after a signal, 1 after a fatal error, 2 for a bad option,
 * key file or address to listen on. */
#define _GNU_SOURCE /* ppoll */
#include <arpa/inet.h>
#include <errno.h>
#include <getopt.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "keyfile.h"
#include "protocol.h"
#include "robot_io.h"
#include "session.h"

#define DEFAULT_PORT 4950
#define DEFAULT_WATCHDOG_MS 300
#define DEFAULT_TELEMETRY_HZ 50
#define BATTERY_PERIOD_US 1000000
#define MAX_DATAGRAMS_PER_WAKE 64 /* keeps telemetry on time under a flood */

struct options {
    const char *bind;
    long port;
    const char *key_file;
    long watchdog_ms;
    long telemetry_hz;
};

/* Everything the loop keeps between iterations. */
struct agent {
    int fd;
    struct k4_key key;
    struct k4_session session;
    struct k4_sensors sensors; /* latest readings, plus the applied set_speed and us_mask */
    uint8_t leds[9];           /* as last applied */
    bool motors_idle;
    bool have_peer;
    struct sockaddr_in peer; /* where the telemetry stream goes */
    uint64_t start_us;
    int ppoll_errno; /* why ppoll failed, for the report */
};

/* Why the loop ended. */
enum outcome {
    OUTCOME_RUNNING,  /* it has not: nothing fatal happened */
    OUTCOME_SIGNAL,   /* SIGTERM or SIGINT */
    OUTCOME_ROBOT_IO, /* a robot_io call failed */
    OUTCOME_PPOLL,    /* ppoll failed (errno in agent.ppoll_errno) */
    OUTCOME_NONCE     /* the watchdog tripped and no new session nonce could be drawn */
};

static volatile sig_atomic_t stop_signal;

/* SIGTERM/SIGINT handler: the loop stops at its next check. */
static void on_signal(int sig) { stop_signal = sig; }

/* Print the options' summary to `to`. */
static void usage(FILE *to)
{
    fprintf(to,
            "usage: swarmrt-agent --key-file FILE [--bind ADDRESS] [--port N] [--watchdog-ms MS] [--telemetry-hz HZ]\n"
            "  --key-file FILE    the robot's key: 64 hex digits, mode 600 (required)\n"
            "  --bind ADDRESS     IPv4 address to listen on (default 127.0.0.1; a lab robot: its Wi-Fi address)\n"
            "  --port N           UDP port (default %d; 0 = any free port, printed at start)\n"
            "  --watchdog-ms MS   stop the wheels after MS without a valid command (default %d)\n"
            "  --telemetry-hz HZ  telemetry rate (default %d)\n",
            DEFAULT_PORT, DEFAULT_WATCHDOG_MS, DEFAULT_TELEMETRY_HZ);
}

/* Parse option `name`'s integer value within [lo, hi], or exit 2 naming the option. */
static long parse_long(const char *name, const char *text, long lo, long hi)
{
    char *end = NULL;
    errno = 0;
    long v = strtol(text, &end, 10);
    if (errno != 0 || end == text || *end != '\0' || v < lo || v > hi) {
        fprintf(stderr, "swarmrt-agent: --%s: expected an integer in %ld..%ld, got '%s'\n", name, lo, hi, text);
        exit(2);
    }
    return v;
}

/* The command line's options, or exit 2 naming the one that is wrong (0 for --help). */
static struct options parse_options(int argc, char *argv[])
{
    static const struct option longs[] = {
        {"bind", required_argument, NULL, 'b'},         {"port", required_argument, NULL, 'p'},
        {"key-file", required_argument, NULL, 'k'},     {"watchdog-ms", required_argument, NULL, 'w'},
        {"telemetry-hz", required_argument, NULL, 't'}, {"help", no_argument, NULL, 'h'},
        {NULL, 0, NULL, 0},
    };
    struct options o = {"127.0.0.1", DEFAULT_PORT, NULL, DEFAULT_WATCHDOG_MS, DEFAULT_TELEMETRY_HZ};
    int c;
    while ((c = getopt_long(argc, argv, "", longs, NULL)) != -1) {
        switch (c) {
        case 'b': o.bind = optarg; break;
        case 'p': o.port = parse_long("port", optarg, 0, 65535); break;
        case 'k': o.key_file = optarg; break;
        case 'w': o.watchdog_ms = parse_long("watchdog-ms", optarg, 10, 60000); break;
        case 't': o.telemetry_hz = parse_long("telemetry-hz", optarg, 1, 1000); break;
        case 'h': usage(stdout); exit(0);
        default: usage(stderr); exit(2);
        }
    }
    if (optind < argc) {
        fprintf(stderr, "swarmrt-agent: unexpected argument '%s'\n", argv[optind]);
        exit(2);
    }
    if (o.key_file == NULL) {
        fprintf(stderr, "swarmrt-agent: --key-file is required: the agent does not run without its key\n");
        exit(2);
    }
    return o;
}

/* Microseconds on CLOCK_MONOTONIC (never steps, keeps counting while the agent is stopped). */
static uint64_t monotonic_us(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000u + (uint64_t)t.tv_nsec / 1000u;
}

/* The UDP socket bound to the options' address. An address or port it cannot listen on
 * (not this machine's, in use, not allowed) is a wrong option value: exit 2 naming
 * --bind and --port; -1 (reason printed) if no socket could be opened at all. */
static int open_socket(const struct options *o)
{
    struct sockaddr_in addr;
    memset(&addr, 0, sizeof addr);
    addr.sin_family = AF_INET;
    addr.sin_port = htons((uint16_t)o->port);
    if (inet_pton(AF_INET, o->bind, &addr.sin_addr) != 1) {
        fprintf(stderr, "swarmrt-agent: --bind: '%s' is not an IPv4 address\n", o->bind);
        exit(2);
    }
    int fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (fd < 0) {
        fprintf(stderr, "swarmrt-agent: cannot open a UDP socket: %s\n", strerror(errno));
        return -1;
    }
    if (bind(fd, (struct sockaddr *)&addr, sizeof addr) != 0) {
        fprintf(stderr, "swarmrt-agent: --bind %s --port %ld: cannot listen there: %s\n", o->bind, o->port,
                strerror(errno));
        exit(2);
    }
    socklen_t len = sizeof addr;
    getsockname(fd, (struct sockaddr *)&addr, &len);
    printf("swarmrt-agent: listening on %s:%u\n", o->bind, ntohs(addr.sin_port));
    fflush(stdout);
    return fd;
}

/* Milliseconds since the agent started: the telemetry's clock_ms and the session's time base. */
static uint32_t clock_ms(const struct agent *a) { return (uint32_t)((monotonic_us() - a->start_us) / 1000u); }

/* Send one telemetry datagram (the stream if hello == NULL). Network errors are not the
 * robot's: the datagram is lost, and the watchdog covers a host that hears nothing. So is
 * one that cannot be signed (k4_mac cannot fail; its result is checked all the same). */
static void send_telemetry(struct agent *a, const struct sockaddr_in *to, const struct k4_hello *hello,
                           uint16_t extra_flags)
{
    struct k4_telemetry t;
    uint8_t out[K4_TELEMETRY_SIZE];
    if (a->motors_idle)
        extra_flags |= K4_FLAG_MOTORS_IDLE;
    k4_session_telemetry(&a->session, clock_ms(a), &a->sensors, hello, extra_flags, &t);
    if (k4_encode_telemetry(&t, &a->key, out))
        sendto(a->fd, out, sizeof out, 0, (const struct sockaddr *)to, sizeof *to);
}

/* Set both wheels to 0 and the motor controller idle; false on a robot I/O error. */
static bool stop_wheels(struct agent *a)
{
    a->sensors.set_speed[0] = a->sensors.set_speed[1] = 0;
    a->motors_idle = true;
    return robot_io_stop();
}

/* Drive with an accepted command; false on a robot I/O error. */
static bool apply(struct agent *a, const struct k4_command *c)
{
    int16_t left = k4_speed_units(c->left_um_s), right = k4_speed_units(c->right_um_s);
    if (!robot_io_set_speed(left, right))
        return false;
    a->sensors.set_speed[0] = left;
    a->sensors.set_speed[1] = right;
    a->motors_idle = false;
    if (memcmp(a->leds, c->leds, sizeof a->leds) != 0) {
        if (!robot_io_set_leds(c->leds))
            return false;
        memcpy(a->leds, c->leds, sizeof a->leds);
    }
    if (a->sensors.us_mask != c->us_mask) {
        if (!robot_io_set_ultrasound(c->us_mask))
            return false;
        a->sensors.us_mask = c->us_mask;
    }
    return true;
}

/* The watchdog at `now_us`: release a silent owner and stop the wheels. The loop judges it on
 * every wake-up and before it handles each datagram, by the last command accepted so far,
 * so after a stall of the agent longer than the watchdog (stopped, or not scheduled) the
 * commands queued meanwhile are stale: the session changes first, and they are refused as
 * an old session's instead of driving the wheels. */
static enum outcome check_watchdog(struct agent *a, uint64_t now_us)
{
    uint64_t now_ms = (now_us - a->start_us) / 1000u;
    uint64_t silent_ms = now_ms - a->session.last_command_ms;
    int tripped = k4_session_expire(&a->session, now_ms);
    if (tripped < 0)
        return OUTCOME_NONCE;
    if (tripped > 0) {
        fprintf(stderr, "swarmrt-agent: watchdog: no valid command for %llu ms (watchdog %u ms), wheels stopped\n",
                (unsigned long long)silent_ms, a->session.watchdog_ms);
        if (!stop_wheels(a))
            return OUTCOME_ROBOT_IO;
    }
    return OUTCOME_RUNNING;
}

/* Handle every datagram waiting (up to a bound). Each is judged at the time it was read,
 * once check_watchdog has run at that time: one read after a stall is judged after the
 * stall, and one read before it was not queued during it. A stall after the clock is read
 * only delays the datagram's handling. Returns OUTCOME_RUNNING, or the fatal error. */
static enum outcome receive(struct agent *a)
{
    for (int i = 0; i < MAX_DATAGRAMS_PER_WAKE; i++) {
        uint8_t buf[K4_MAX_SIZE + 1]; /* one byte more than any datagram: longer ones arrive cut and are refused */
        struct sockaddr_in src;
        socklen_t src_len = sizeof src;
        ssize_t n = recvfrom(a->fd, buf, sizeof buf, MSG_DONTWAIT, (struct sockaddr *)&src, &src_len);
        uint64_t now_us = monotonic_us(); /* after the read, never before it */
        enum outcome fatal = check_watchdog(a, now_us);
        if (fatal != OUTCOME_RUNNING)
            return fatal;
        if (n < 0)
            return OUTCOME_RUNNING; /* nothing more (EAGAIN) or a transient socket error: the watchdog covers it */
        struct k4_command command;
        struct k4_hello hello;
        uint64_t previous_owner = a->session.owner;
        uint64_t now = (now_us - a->start_us) / 1000u;
        switch (k4_session_handle(&a->session, &a->key, buf, (size_t)n, now, &command, &hello)) {
        case K4_EVENT_COMMAND:
            a->peer = src;
            a->have_peer = true;
            if (previous_owner != command.host_id)
                fprintf(stderr, "swarmrt-agent: host %016llx at %s:%u took control\n",
                        (unsigned long long)command.host_id, inet_ntoa(src.sin_addr), ntohs(src.sin_port));
            if (!apply(a, &command))
                return OUTCOME_ROBOT_IO;
            break;
        case K4_EVENT_HELLO:
            send_telemetry(a, &src, &hello, 0);
            break;
        case K4_EVENT_REJECTED:
            break;
        }
    }
    return OUTCOME_RUNNING;
}

/* The loop, until a signal or a fatal error. */
static enum outcome run(struct agent *a, long telemetry_hz, const sigset_t *wait_mask)
{
    const uint64_t period_us = 1000000u / (uint64_t)telemetry_hz;
    uint64_t next_telemetry = monotonic_us(), next_battery = next_telemetry;
    struct pollfd pfd = {a->fd, POLLIN, 0};
    while (!stop_signal) {
        uint64_t now = monotonic_us();
        uint64_t wait_us = next_telemetry > now ? next_telemetry - now : 0;
        int64_t deadline_ms = k4_session_ms_to_deadline(&a->session, (now - a->start_us) / 1000u);
        if (deadline_ms >= 0 && (uint64_t)deadline_ms * 1000u < wait_us)
            wait_us = (uint64_t)deadline_ms * 1000u;
        struct timespec timeout = {(time_t)(wait_us / 1000000u), (long)(wait_us % 1000000u) * 1000};
        int ready = ppoll(&pfd, 1, &timeout, wait_mask);
        if (ready < 0 && errno != EINTR) {
            a->ppoll_errno = errno;
            return OUTCOME_PPOLL;
        }
        if (stop_signal)
            break;
        enum outcome fatal = ready > 0 ? receive(a) : check_watchdog(a, monotonic_us());
        if (fatal != OUTCOME_RUNNING)
            return fatal;

        now = monotonic_us();
        if (now >= next_telemetry) {
            bool battery = now >= next_battery;
            if (!robot_io_read(&a->sensors, battery))
                return OUTCOME_ROBOT_IO;
            if (battery)
                next_battery = now + BATTERY_PERIOD_US;
            if (a->have_peer)
                send_telemetry(a, &a->peer, NULL, 0);
            next_telemetry += period_us;
            if (next_telemetry <= now) /* fell behind: keep the period, drop the backlog */
                next_telemetry = now + period_us;
        }
    }
    return OUTCOME_SIGNAL;
}

/* Say on stderr why the loop ended. */
static void report(enum outcome outcome, const struct agent *a)
{
    switch (outcome) {
    case OUTCOME_RUNNING: /* not an ending: run() never returns it */
    case OUTCOME_SIGNAL:
        fprintf(stderr, "swarmrt-agent: signal %d, stopping\n", (int)stop_signal);
        break;
    case OUTCOME_ROBOT_IO:
        fprintf(stderr, "swarmrt-agent: robot I/O error, stopping the wheels and exiting\n");
        break;
    case OUTCOME_PPOLL:
        fprintf(stderr, "swarmrt-agent: ppoll failed: %s; stopping the wheels and exiting\n",
                strerror(a->ppoll_errno));
        break;
    case OUTCOME_NONCE:
        fprintf(stderr, "swarmrt-agent: watchdog tripped, but no new session nonce from /dev/urandom;"
                        " stopping the wheels and exiting\n");
        break;
    }
}

int main(int argc, char *argv[])
{
    struct options o = parse_options(argc, argv);
    static struct agent a; /* static: zeroed, and off the small robot stack */
    if (!k4_load_key_file(o.key_file, &a.key))
        return 2;

    /* SIGTERM/SIGINT are blocked except inside ppoll, so a signal can never slip in between
     * the check of stop_signal and the wait. */
    struct sigaction action;
    memset(&action, 0, sizeof action);
    action.sa_handler = on_signal;
    sigemptyset(&action.sa_mask);
    sigaction(SIGTERM, &action, NULL);
    sigaction(SIGINT, &action, NULL);
    sigset_t blocked, wait_mask;
    sigemptyset(&blocked);
    sigaddset(&blocked, SIGTERM);
    sigaddset(&blocked, SIGINT);
    sigprocmask(SIG_BLOCK, &blocked, &wait_mask);
    sigdelset(&wait_mask, SIGTERM);
    sigdelset(&wait_mask, SIGINT);

    a.start_us = monotonic_us();
    a.fd = open_socket(&o);
    if (a.fd < 0)
        return 1;
    if (!k4_session_init(&a.session, (uint32_t)o.watchdog_ms)) {
        fprintf(stderr, "swarmrt-agent: no random session nonce from /dev/urandom\n");
        return 1;
    }
    for (int i = 0; i < 5; i++)
        a.sensors.ultrasound[i] = 2000; /* off until a command switches them on */
    a.motors_idle = true;
    if (!robot_io_open()) {
        robot_io_close();
        return 1;
    }

    enum outcome outcome = run(&a, o.telemetry_hz, &wait_mask);
    report(outcome, &a);
    /* Stop the wheels (after a robot I/O error too: as far as the robot still answers), then
     * tell the host: fresh readings showing the stop, or IO_ERROR if the robot failed. */
    bool robot_ok = stop_wheels(&a) && outcome != OUTCOME_ROBOT_IO;
    if (robot_ok)
        robot_ok = robot_io_read(&a.sensors, false);
    if (!robot_ok && outcome != OUTCOME_ROBOT_IO)
        fprintf(stderr, "swarmrt-agent: robot I/O error while stopping the wheels\n");
    if (a.have_peer)
        send_telemetry(&a, &a.peer, NULL, robot_ok ? 0 : K4_FLAG_IO_ERROR);
    robot_io_close();
    close(a.fd);
    return outcome == OUTCOME_SIGNAL && robot_ok ? 0 : 1;
}
