/* twin_opts.c - the twin's command line (usage text, option parsing with a message naming the bad option). */
#include "twin.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>

static void usage(FILE *f)
{
    fprintf(
        f,
        "usage: pyranav-twin [--serial pty|tcp:PORT] [--can tcp:PORT] [--sim tcp:PORT] [--storage FILE]\n"
        "                    [--unit-id N] [--sensors N] [--exit-after-idle S] [--help]\n"
        "\n"
        "The pyranav firmware core running on this host (the 'twin'). It speaks the pyranav wire protocol\n"
        "(COBS + CRC frames, see protocols/) on a serial endpoint and, with --can, CAN frames through a\n"
        "socketcand-protocol server (python-can: interface='socketcand', host='127.0.0.1', port=P, channel='can0').\n"
        "\n"
        "options:\n"
        "  --serial pty       create a pseudo-terminal in raw mode (default)\n"
        "  --serial tcp:PORT  listen on 127.0.0.1:PORT for one serial client (PORT 0 = ephemeral);\n"
        "                     a new connection replaces the previous one (a new session: the frame parser\n"
        "                     and an unfinished calibration upload are reset)\n"
        "  --can tcp:PORT     socketcand server on 127.0.0.1:PORT, bus name can0 (PORT 0 = ephemeral)\n"
        "  --sim tcp:PORT     a simulated unit with sensors: four MPU-9250/AK8963 register models behind the\n"
        "                     real driver (LIVE mode works), fed by the bench's control channel on\n"
        "                     127.0.0.1:PORT (bench/unit; messages in firmware/ports/twin/twin_sim.h); the\n"
        "                     unit's clock follows that channel in lockstep mode. Without it: replay only\n"
        "  --storage FILE     persistent calibration storage: two %u-byte slots (A, B) in FILE, created\n"
        "                     filled with 0xFF if missing; without it storage lives in RAM and is lost on exit\n"
        "  --unit-id N        unit id reported by the board (0..4294967295, default 0); an uploaded\n"
        "                     calibration must carry it\n"
        "  --sensors N        sensors fitted on the unit (1..4, default 4); an uploaded calibration must have\n"
        "                     as many\n"
        "  --exit-after-idle S  exit (code 0) after S seconds without received bytes or frames (0 = never)\n"
        "  --help             this text\n"
        "\n"
        "On start it prints, one per line and flushed:\n"
        "  SERIAL pty /dev/pts/N   or   SERIAL tcp 127.0.0.1:PORT\n"
        "  CAN socketcand 127.0.0.1:PORT can0      (only with --can)\n"
        "  SIM tcp 127.0.0.1:PORT                  (only with --sim)\n"
        "  READY\n"
        "SIGTERM or SIGINT: clean shutdown, exit 0.\n"
        "exit codes: 0 clean shutdown, 2 bad command line, 3 cannot create an endpoint or open storage,\n"
        "            4 core init failed, 5 I/O error while running\n",
        TWIN_SLOT_SIZE);
}

static int parse_uint(const char *s, unsigned long max, unsigned long *out)
{
    char *end;
    errno = 0;
    if (!s || !*s || *s == '-') {
        return -1;
    }
    unsigned long v = strtoul(s, &end, 10);
    if (errno || *end || v > max) {
        return -1;
    }
    *out = v;
    return 0;
}

static int bad(FILE *err, const char *what, const char *v, const char *expect)
{
    fprintf(err, "pyranav-twin: error: %s '%s': expected %s\n", what, v, expect);
    return EXIT_USAGE;
}

/* One option with its value; -1 ok, else the exit code. */
static int take(twin_opts_t *o, const char *a, const char *v, FILE *err)
{
    if (!strcmp(a, "--serial")) {
        if (!strncmp(v, "tcp:", 4)) {
            if (parse_uint(v + 4, 65535, &o->ser_port) < 0) {
                return bad(err, "--serial", v, "tcp:PORT with PORT 0..65535");
            }
            o->ser_tcp = 1;
        } else if (!strcmp(v, "pty")) {
            o->ser_tcp = 0;
        } else {
            return bad(err, "--serial", v, "'pty' or 'tcp:PORT'");
        }
    } else if (!strcmp(a, "--can")) {
        if (strncmp(v, "tcp:", 4) || parse_uint(v + 4, 65535, &o->can_port) < 0) {
            return bad(err, "--can", v, "tcp:PORT with PORT 0..65535");
        }
        o->can = 1;
    } else if (!strcmp(a, "--sim")) {
        if (strncmp(v, "tcp:", 4) || parse_uint(v + 4, 65535, &o->sim_port) < 0) {
            return bad(err, "--sim", v, "tcp:PORT with PORT 0..65535");
        }
        o->sim = 1;
    } else if (!strcmp(a, "--storage")) {
        o->storage = v;
    } else if (!strcmp(a, "--unit-id")) {
        if (parse_uint(v, 4294967295ul, &o->unit_id) < 0) {
            return bad(err, "--unit-id", v, "an integer 0..4294967295");
        }
    } else if (!strcmp(a, "--sensors")) {
        if (parse_uint(v, PN_MAX_SENSORS, &o->n_sensors) < 0 || o->n_sensors < 1) {
            return bad(err, "--sensors", v, "an integer 1..4");
        }
    } else {
        if (parse_uint(v, 86400u * 365u, &o->idle_s) < 0) {
            return bad(err, "--exit-after-idle", v, "seconds >= 0");
        }
    }
    return -1;
}

int twin_parse_args(int argc, char **argv, twin_opts_t *o, FILE *out, FILE *err)
{
    memset(o, 0, sizeof *o);
    o->n_sensors = PN_MAX_SENSORS;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
            usage(out);
            return EXIT_OK;
        }
        int takes = !strcmp(a, "--serial") || !strcmp(a, "--can") || !strcmp(a, "--sim") || !strcmp(a, "--storage") ||
                    !strcmp(a, "--unit-id") || !strcmp(a, "--sensors") || !strcmp(a, "--exit-after-idle");
        if (!takes) {
            fprintf(err, "pyranav-twin: error: unknown option '%s' (see --help)\n", a);
            return EXIT_USAGE;
        }
        if (i + 1 >= argc) {
            fprintf(err, "pyranav-twin: error: option %s needs a value (see --help)\n", a);
            return EXIT_USAGE;
        }
        int rc = take(o, a, argv[++i], err);
        if (rc >= 0) {
            return rc;
        }
    }
    return -1;
}
