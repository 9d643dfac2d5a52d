/* swarmrt-agent: the on-robot end of agent/PROTOCOL.md.
 *
 * One thread, one UDP socket, one loop: wait (ppoll) for a datagram, the next telemetry
 * time or the watchdog deadline, whichever is first. Commands drive the wheels only
 * through session.c's rules; the wheels stop when the owner is silent for the watchdog
 * time, on SIGTERM/SIGINT, and on any robot I/O error. No allocation after start-up. */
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
};

static volatile sig_atomic_t stop_signal;

static void on_signal(int sig) { stop_signal = sig; }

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

static uint64_t monotonic_us(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000u + (uint64_t)t.tv_nsec / 1000u;
}

/* The UDP socket bound to the options' address, or -1 (reason printed). */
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
    if (fd < 0 || bind(fd, (struct sockaddr *)&addr, sizeof addr) != 0) {
        fprintf(stderr, "swarmrt-agent: cannot bind %s:%ld: %s\n", o->bind, o->port, strerror(errno));
        if (fd >= 0)
            close(fd);
        return -1;
    }
    socklen_t len = sizeof addr;
    getsockname(fd, (struct sockaddr *)&addr, &len);
    printf("swarmrt-agent: listening on %s:%u\n", o->bind, ntohs(addr.sin_port));
    fflush(stdout);
    return fd;
}

static uint32_t clock_ms(const struct agent *a) { return (uint32_t)((monotonic_us() - a->start_us) / 1000u); }

/* Send one telemetry datagram (the stream if hello == NULL). Network errors are not the
 * robot's: the datagram is lost, and the watchdog covers a host that hears nothing. */
static bool send_telemetry(struct agent *a, const struct sockaddr_in *to, const struct k4_hello *hello,
                           uint16_t extra_flags)
{
    struct k4_telemetry t;
    uint8_t out[K4_TELEMETRY_SIZE];
    if (a->motors_idle)
        extra_flags |= K4_FLAG_MOTORS_IDLE;
    k4_session_telemetry(&a->session, clock_ms(a), &a->sensors, hello, extra_flags, &t);
    if (!k4_encode_telemetry(&t, &a->key, out))
        return false;
    sendto(a->fd, out, sizeof out, 0, (const struct sockaddr *)to, sizeof *to);
    return true;
}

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

/* Handle every datagram waiting (up to a bound); false on a robot I/O error. */
static bool receive(struct agent *a)
{
    for (int i = 0; i < MAX_DATAGRAMS_PER_WAKE; i++) {
        uint8_t buf[K4_MAX_SIZE + 1]; /* one byte more than any datagram: longer ones arrive cut and are refused */
        struct sockaddr_in src;
        socklen_t src_len = sizeof src;
        ssize_t n = recvfrom(a->fd, buf, sizeof buf, MSG_DONTWAIT, (struct sockaddr *)&src, &src_len);
        if (n < 0)
            return true; /* nothing more (EAGAIN) or a transient socket error: the watchdog covers it */
        struct k4_command command;
        struct k4_hello hello;
        uint64_t previous_owner = a->session.owner;
        uint64_t now = (monotonic_us() - a->start_us) / 1000u;
        switch (k4_session_handle(&a->session, &a->key, buf, (size_t)n, now, &command, &hello)) {
        case K4_EVENT_COMMAND:
            a->peer = src;
            a->have_peer = true;
            if (previous_owner != command.host_id)
                fprintf(stderr, "swarmrt-agent: host %016llx at %s:%u took control\n",
                        (unsigned long long)command.host_id, inet_ntoa(src.sin_addr), ntohs(src.sin_port));
            if (!apply(a, &command))
                return false;
            break;
        case K4_EVENT_HELLO:
            if (!send_telemetry(a, &src, &hello, 0))
                return false;
            break;
        case K4_EVENT_REJECTED:
            break;
        }
    }
    return true;
}

/* The loop; returns the exit status. */
static int run(struct agent *a, long telemetry_hz, const sigset_t *wait_mask)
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
            perror("swarmrt-agent: ppoll");
            return 1;
        }
        if (stop_signal)
            break;
        if (ready > 0 && !receive(a))
            return 1;

        now = monotonic_us();
        int tripped = k4_session_expire(&a->session, (now - a->start_us) / 1000u);
        if (tripped < 0)
            return 1;
        if (tripped > 0) {
            fprintf(stderr, "swarmrt-agent: watchdog: no valid command for %u ms, wheels stopped\n",
                    a->session.watchdog_ms);
            if (!stop_wheels(a))
                return 1;
        }
        if (now >= next_telemetry) {
            bool battery = now >= next_battery;
            if (!robot_io_read(&a->sensors, battery))
                return 1;
            if (battery)
                next_battery = now + BATTERY_PERIOD_US;
            if (a->have_peer && !send_telemetry(a, &a->peer, NULL, 0))
                return 1;
            next_telemetry += period_us;
            if (next_telemetry <= now) /* fell behind: keep the period, drop the backlog */
                next_telemetry = now + period_us;
        }
    }
    fprintf(stderr, "swarmrt-agent: signal %d, stopping\n", (int)stop_signal);
    return 0;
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

    int status = run(&a, o.telemetry_hz, &wait_mask);
    if (status != 0) {
        fprintf(stderr, "swarmrt-agent: robot I/O error, stopping the wheels and exiting\n");
        stop_wheels(&a);
        if (a.have_peer)
            send_telemetry(&a, &a.peer, NULL, K4_FLAG_IO_ERROR);
    } else if (!stop_wheels(&a)) {
        status = 1;
    } else if (a.have_peer && robot_io_read(&a.sensors, false)) {
        send_telemetry(&a, &a.peer, NULL, 0); /* tells the host the robot has stopped */
    }
    robot_io_close();
    close(a.fd);
    return status;
}
