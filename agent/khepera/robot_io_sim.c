/* robot_io.h for the host build: a simulated Khepera IV in a 2 m square arena.
 *
 * The wheels follow the set speeds at once (no profile) while the motor controller is
 * not idle; the pose, the encoders (100 pulses per speed unit and second, as
 * 0.6781 mm/s / 0.006781 mm) and the sensors follow the wheels in real time. The
 * infrared and ultrasound readings come from the distance to the arena's walls along
 * each sensor's direction: plausible values, not a calibrated sensor model. */
#include "robot_io.h"

#include <math.h>
#include <time.h>

#define PI 3.14159265358979323846
#define ARENA_HALF_MM 1000.0
#define BODY_RADIUS_MM 70.4
#define WHEEL_DISTANCE_MM 105.4
#define SPEED_UNIT_MM_S 0.6781
#define PULSES_PER_UNIT_S 100.0
#define IR_DECAY_MM 20.0 /* reflected light falls off over about this distance */

/* Sensor directions relative to the heading, in libkhepera's order. */
static const double IR_ANGLES[8] = {3 * PI / 4, PI / 2, PI / 4, 0, -PI / 4, -PI / 2, -3 * PI / 4, PI};
static const double US_ANGLES[5] = {PI / 2, PI / 4, 0, -PI / 4, -PI / 2};

static struct {
    bool open;
    bool idle;
    int16_t set[2];
    double x, y, heading;   /* mm, mm, rad */
    double pulses[2];
    struct timespec last;
} sim;

/* Seconds from `then` to `now`. */
static double seconds_since(const struct timespec *then, const struct timespec *now)
{
    return (double)(now->tv_sec - then->tv_sec) + (double)(now->tv_nsec - then->tv_nsec) * 1e-9;
}

/* v limited to [lo, hi]. */
static double clamp(double v, double lo, double hi) { return v < lo ? lo : v > hi ? hi : v; }

/* Move the robot with its current wheel speeds up to now. */
static void advance(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    double dt = seconds_since(&sim.last, &now);
    sim.last = now;
    if (sim.idle || dt <= 0)
        return;
    double left = sim.set[0] * SPEED_UNIT_MM_S, right = sim.set[1] * SPEED_UNIT_MM_S;
    double forward = (left + right) / 2 * dt;
    double turn = (right - left) / WHEEL_DISTANCE_MM * dt;
    double mid = sim.heading + turn / 2;
    double limit = ARENA_HALF_MM - BODY_RADIUS_MM;
    sim.x = clamp(sim.x + forward * cos(mid), -limit, limit);
    sim.y = clamp(sim.y + forward * sin(mid), -limit, limit);
    sim.heading = remainder(sim.heading + turn, 2 * PI);
    for (int i = 0; i < 2; i++)
        sim.pulses[i] += sim.set[i] * PULSES_PER_UNIT_S * dt;
}

/* Distance (mm) from the body's rim to the arena wall along `angle` from the heading. */
static double wall_distance(double angle)
{
    double a = sim.heading + angle, dx = cos(a), dy = sin(a);
    double tx = fabs(dx) < 1e-12 ? INFINITY : ((dx > 0 ? ARENA_HALF_MM : -ARENA_HALF_MM) - sim.x) / dx;
    double ty = fabs(dy) < 1e-12 ? INFINITY : ((dy > 0 ? ARENA_HALF_MM : -ARENA_HALF_MM) - sim.y) / dy;
    double d = (tx < ty ? tx : ty) - BODY_RADIUS_MM;
    return d > 0 ? d : 0;
}

bool robot_io_open(void)
{
    sim.open = true;
    sim.idle = true;
    clock_gettime(CLOCK_MONOTONIC, &sim.last);
    return true;
}

bool robot_io_set_speed(int16_t left, int16_t right)
{
    advance();
    sim.idle = false;
    sim.set[0] = left;
    sim.set[1] = right;
    return sim.open;
}

bool robot_io_stop(void)
{
    advance();
    sim.set[0] = sim.set[1] = 0;
    sim.idle = true;
    return sim.open;
}

bool robot_io_set_leds(const uint8_t rgb[9])
{
    (void)rgb;
    return sim.open;
}

bool robot_io_set_ultrasound(uint8_t mask)
{
    (void)mask;
    return sim.open;
}

bool robot_io_read(struct k4_sensors *out, bool battery)
{
    advance();
    for (int i = 0; i < 2; i++) {
        out->encoders[i] = (int32_t)lround(fmod(sim.pulses[i], 2147483648.0));
        out->speed[i] = sim.idle ? 0 : sim.set[i];
    }
    for (int i = 0; i < 8; i++)
        out->ir[i] = (uint16_t)lround(3 + 1000 * exp(-wall_distance(IR_ANGLES[i]) / IR_DECAY_MM));
    for (int i = 0; i < 4; i++)
        out->ground[i] = 800; /* a light floor */
    for (int i = 0; i < 5; i++) {
        double cm = wall_distance(US_ANGLES[i]) / 10;
        int16_t reading = cm < 25 ? 0 : cm > 250 ? 1000 : (int16_t)lround(cm);
        out->ultrasound[i] = (out->us_mask >> i & 1) ? reading : 2000;
    }
    if (battery) {
        out->battery_pct = 87;
        out->battery_current_ma = (int16_t)(sim.idle ? -150 : -400);
        out->battery_temp_cc = 2950;
        out->battery_mv = 7800;
    }
    return sim.open;
}

void robot_io_close(void)
{
    robot_io_stop();
    sim.open = false;
}
