/* The robot's actuators and sensors, the only place the agent touches hardware.
 *
 * Two implementations: robot_io_kh4.c calls libkhepera on the Khepera IV (`make robot`),
 * robot_io_sim.c moves a simulated differential-drive robot for the host build
 * (`make host`). Every function but robot_io_close (which returns nothing) returns false
 * when the hardware call failed; the agent then stops the wheels and exits. Speeds are
 * libkhepera speed units (0.6781 mm/s). */
#ifndef K4_ROBOT_IO_H
#define K4_ROBOT_IO_H

#include <stdbool.h>
#include <stdint.h>

#include "protocol.h"

/* Open the robot (kh4_init, knet_open of the dsPic) and leave it safe: wheels idle,
 * ultrasound off, LEDs off. Prints the reason to stderr on failure. */
bool robot_io_open(void);

/* Drive the wheels at `left`, `right` speed units (within +-K4_MAX_SPEED_UNITS), switching
 * the motor controller to speed-profile mode if it is idle. */
bool robot_io_set_speed(int16_t left, int16_t right);

/* Stop: set both speeds to 0, then put the motor controller in idle mode. */
bool robot_io_stop(void);

/* Set the three RGB LEDs: left R G B, right R G B, back R G B, each 0..63. */
bool robot_io_set_leds(const uint8_t rgb[9]);

/* Switch the ultrasound sensors in `mask` on and the others off (bit 0 left .. bit 4 right). */
bool robot_io_set_ultrasound(uint8_t mask);

/* Read encoders, measured speeds, infrared (ring and ground) and the ultrasound of the
 * sensors switched on into *out; the battery fields too if `battery`. Leaves us_mask and
 * set_speed alone (the agent keeps those). */
bool robot_io_read(struct k4_sensors *out, bool battery);

/* Leave the robot safe (stopped, idle, LEDs and ultrasound off) and release it. Safe to
 * call after a failed open. */
void robot_io_close(void);

#endif
