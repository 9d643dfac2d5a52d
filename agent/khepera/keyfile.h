/* Loading the robot's key file: 64 hex digits (surrounding whitespace allowed), readable
 * by its owner only. */
#ifndef K4_KEYFILE_H
#define K4_KEYFILE_H

#include <stdbool.h>

#include "mac.h"

/* Parse 64 hex digits (with optional surrounding whitespace) into *key. */
bool k4_parse_key(const char *text, struct k4_key *key);

/* Read the key in `path` into *key. On failure returns false and prints why to stderr
 * ("swarmrt-agent: --key-file PATH: ..."):
 * missing or unreadable file, not a regular file, readable or writable by group or others,
 * or not a key. */
bool k4_load_key_file(const char *path, struct k4_key *key);

#endif
