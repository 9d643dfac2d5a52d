#include "keyfile.h"

#include <ctype.h>
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

/* The value of hex digit `c` (either case), or -1 if it is not one. */
static int hex_value(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    c = (char)tolower((unsigned char)c);
    return c >= 'a' && c <= 'f' ? c - 'a' + 10 : -1;
}

bool k4_parse_key(const char *text, struct k4_key *key)
{
    while (isspace((unsigned char)*text))
        text++;
    for (int i = 0; i < K4_KEY_LEN; i++) {
        int hi = hex_value(text[2 * i]);
        int lo = hi < 0 ? -1 : hex_value(text[2 * i + 1]);
        if (lo < 0)
            return false;
        key->bytes[i] = (uint8_t)(hi << 4 | lo);
    }
    for (text += 2 * K4_KEY_LEN; *text != '\0'; text++)
        if (!isspace((unsigned char)*text))
            return false;
    return true;
}

bool k4_load_key_file(const char *path, struct k4_key *key)
{
    int fd = open(path, O_RDONLY);
    if (fd < 0) {
        fprintf(stderr, "swarmrt-agent: --key-file %s: %s\n", path, strerror(errno));
        return false;
    }
    struct stat st;
    char text[160];
    ssize_t got = -1;
    bool ok = false;
    if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode))
        fprintf(stderr, "swarmrt-agent: --key-file %s: not a regular file\n", path);
    else if ((st.st_mode & (S_IRWXG | S_IRWXO)) != 0)
        fprintf(stderr, "swarmrt-agent: --key-file %s: group or others may access it; run chmod 600 %s\n", path, path);
    else if ((got = read(fd, text, sizeof text - 1)) < 0)
        fprintf(stderr, "swarmrt-agent: --key-file %s: %s\n", path, strerror(errno));
    else {
        text[got] = '\0';
        ok = k4_parse_key(text, key);
        if (!ok)
            fprintf(stderr, "swarmrt-agent: --key-file %s: not a key (expected %d hex digits)\n", path, 2 * K4_KEY_LEN);
    }
    memset(text, 0, sizeof text);
    close(fd);
    return ok;
}
