/* robot_io.h on a real Khepera IV through K-Team's libkhepera (built by `make robot`).
 *
 * Buffer layouts are libkhepera's: kh4_proximity_ir gives 12 little-endian u16 (8 ring
 * sensors, then 4 ground), kh4_measure_us 5 little-endian i16 in cm, kh4_battery_status
 * 12 bytes (status; remaining mAh; capacity %; current x 0.07813 mA; average current;
 * temperature x 0.003906 degC; voltage x 9.76 mV). */
#include "robot_io.h"

#include <stdio.h>

#include <khepera/khepera.h>

/* Speed-profile limits written at open: acceleration increment, divider, minimum speeds
 * for acceleration and deceleration (K-Team's example values) and a maximum equal to the
 * agent's clamp, so the profile never caps a commanded speed below it. Check in the lab. */
#define PROFILE_ACC_INC 3
#define PROFILE_ACC_DIV 0
#define PROFILE_MIN_SPEED_ACC 20
#define PROFILE_MIN_SPEED_DEC 1

static knet_dev_t *dspic;
static bool driving; /* the motor controller is in speed-profile mode */

/* The little-endian u16 at b (libkhepera's reply buffers). */
static uint16_t le16(const unsigned char *b) { return (uint16_t)(b[0] | b[1] << 8); }

bool robot_io_open(void)
{
    if (kh4_init(0, NULL) != 0) {
        fprintf(stderr, "robot: kh4_init failed\n");
        return false;
    }
    dspic = knet_open("Khepera4:dsPic", KNET_BUS_I2C, 0, NULL);
    if (dspic == NULL) {
        fprintf(stderr, "robot: cannot open Khepera4:dsPic on I2C\n");
        return false;
    }
    if (kh4_SetSpeedProfile(PROFILE_ACC_INC, PROFILE_ACC_DIV, PROFILE_MIN_SPEED_ACC, PROFILE_MIN_SPEED_DEC,
                            K4_MAX_SPEED_UNITS, dspic) < 0) {
        fprintf(stderr, "robot: kh4_SetSpeedProfile failed\n");
        return false;
    }
    static const uint8_t off[9] = {0};
    return robot_io_stop() && robot_io_set_leds(off) && robot_io_set_ultrasound(0);
}

bool robot_io_set_speed(int16_t left, int16_t right)
{
    if (!driving) {
        if (kh4_SetMode(kh4RegSpeedProfile, dspic) < 0)
            return false;
        driving = true;
    }
    return kh4_set_speed(left, right, dspic) >= 0;
}

bool robot_io_stop(void)
{
    if (dspic == NULL)
        return false;
    /* Both calls are attempted even if the first fails: idle mode alone also stops the drive. */
    bool stopped = kh4_set_speed(0, 0, dspic) >= 0;
    bool idle = kh4_SetMode(kh4RegIdle, dspic) >= 0;
    driving = !idle;
    return stopped && idle;
}

bool robot_io_set_leds(const uint8_t rgb[9])
{
    return kh4_SetRGBLeds((char)rgb[0], (char)rgb[1], (char)rgb[2], (char)rgb[3], (char)rgb[4], (char)rgb[5],
                          (char)rgb[6], (char)rgb[7], (char)rgb[8], dspic) >= 0;
}

bool robot_io_set_ultrasound(uint8_t mask) { return kh4_activate_us((char)mask, dspic) >= 0; }

bool robot_io_read(struct k4_sensors *out, bool battery)
{
    int left = 0, right = 0;
    if (kh4_get_position(&left, &right, dspic) < 0)
        return false;
    out->encoders[0] = left;
    out->encoders[1] = right;
    if (kh4_get_speed(&left, &right, dspic) < 0)
        return false;
    out->speed[0] = (int16_t)left;
    out->speed[1] = (int16_t)right;

    unsigned char buf[32];
    if (kh4_proximity_ir((char *)buf, dspic) < 0)
        return false;
    for (int i = 0; i < 8; i++)
        out->ir[i] = le16(buf + 2 * i);
    for (int i = 0; i < 4; i++)
        out->ground[i] = le16(buf + 16 + 2 * i);

    if (out->us_mask != 0 && kh4_measure_us((char *)buf, dspic) < 0)
        return false;
    for (int i = 0; i < 5; i++)
        out->ultrasound[i] = (out->us_mask >> i & 1) ? (int16_t)le16(buf + 2 * i) : (int16_t)KH4_US_DISABLED_SENSOR;

    if (battery) {
        if (kh4_battery_status((char *)buf, dspic) < 0)
            return false;
        out->battery_pct = buf[3];
        out->battery_current_ma = (int16_t)((int16_t)le16(buf + 4) * 0.07813);
        out->battery_temp_cc = (int16_t)((int16_t)le16(buf + 8) * 0.3906);
        out->battery_mv = (uint16_t)(le16(buf + 10) * 9.76);
    }
    return true;
}

void robot_io_close(void)
{
    static const uint8_t off[9] = {0};
    if (dspic == NULL)
        return;
    robot_io_stop();
    robot_io_set_leds(off);
    robot_io_set_ultrasound(0);
    knet_close(dspic);
    dspic = NULL;
}
