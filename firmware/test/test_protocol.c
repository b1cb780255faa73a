/*
 * test_protocol.c - the firmware's frame parser, compiled for the host and
 * fed the shared test vectors (test/vectors.txt, also read by the Rust
 * tests in tests/protocol.rs).
 *
 *   cc -std=c99 -Imimic_arm/src test/test_protocol.c mimic_arm/src/mimic_protocol.c
 *   ./test_protocol test/vectors.txt
 *
 * For every frame vector it builds the message from its description and
 * compares the payload and wire bytes, decodes the wire bytes back, and
 * checks that every single-byte corruption (each position, each of the 255
 * other values) and every truncation is rejected and never accepted. Exits 0
 * when everything passes, 1 otherwise, printing what failed.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "mimic_protocol.h"

#define MAX_LINE 1024
#define MAX_BYTES 128
#define MAX_FRAMES 64

static int g_failures, g_line;
static unsigned long g_corruptions, g_truncations;

#define FAIL(...)                                                                          \
    do {                                                                                   \
        fprintf(stderr, "test_protocol: line %d: ", g_line);                               \
        fprintf(stderr, __VA_ARGS__);                                                      \
        fputc('\n', stderr);                                                               \
        g_failures++;                                                                      \
    } while (0)

static struct {
    char name[64];
    uint8_t wire[MAX_BYTES];
    size_t wire_len;
    mp_msg msg;
} g_frames[MAX_FRAMES];
static int g_nframes;

static char *trim(char *s)
{
    char *e;
    while (*s == ' ' || *s == '\t')
        s++;
    e = s + strlen(s);
    while (e > s && (e[-1] == ' ' || e[-1] == '\t' || e[-1] == '\n' || e[-1] == '\r'))
        *--e = 0;
    return s;
}

/* Parses space-separated hex bytes ("-" = none). Returns count or -1. */
static int parse_hex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    if (strcmp(s, "-") == 0)
        return 0;
    while (*s) {
        unsigned v;
        int used;
        while (*s == ' ')
            s++;
        if (!*s)
            break;
        if (sscanf(s, "%2x%n", &v, &used) != 1 || used != 2 || n >= cap)
            return -1;
        out[n++] = (uint8_t)v;
        s += used;
    }
    return (int)n;
}

static int hex_eq(const uint8_t *a, size_t na, const uint8_t *b, size_t nb)
{
    return na == nb && memcmp(a, b, na) == 0;
}

static void print_hex(const char *what, const uint8_t *b, size_t n)
{
    size_t i;
    fprintf(stderr, "  %s:", what);
    for (i = 0; i < n; i++)
        fprintf(stderr, " %02x", b[i]);
    fputc('\n', stderr);
}

/* key=value lookup in a description; returns the value or NULL. */
static const char *field(char **keys, int nkeys, const char *key)
{
    int i;
    size_t k = strlen(key);
    for (i = 0; i < nkeys; i++)
        if (strncmp(keys[i], key, k) == 0 && keys[i][k] == '=')
            return keys[i] + k + 1;
    return NULL;
}

static int num(char **keys, int nkeys, const char *key, unsigned long *out)
{
    const char *v = field(keys, nkeys, key);
    char *end;
    if (!v)
        return 0;
    *out = strtoul(v, &end, 10);
    return *end == 0;
}

/* "a,b,c" into us[]; returns count or -1. */
static int list16(const char *v, uint16_t *us)
{
    int n = 0;
    char *end;
    if (!v)
        return -1;
    if (!*v)
        return 0;
    for (;;) {
        unsigned long x = strtoul(v, &end, 10);
        if (end == v || n >= (int)MP_MAX_JOINTS || x > 65535)
            return -1;
        us[n++] = (uint16_t)x;
        if (*end == 0)
            return n;
        if (*end != ',')
            return -1;
        v = end + 1;
    }
}

#define NUM(key, dst)                                                                      \
    do {                                                                                   \
        unsigned long v_;                                                                  \
        if (!num(keys, nkeys, key, &v_)) {                                                 \
            FAIL("missing or bad %s", key);                                                \
            return 0;                                                                      \
        }                                                                                  \
        dst = v_;                                                                          \
    } while (0)

/* Builds a message from "TYPE key=value ..." tokens. */
static int describe(char **tok, int ntok, mp_msg *m)
{
    char **keys = tok + 1;
    int nkeys = ntok - 1, n;
    memset(m, 0, sizeof *m);
    NUM("seq", m->seq);
    if (strcmp(tok[0], "HELLO") == 0) {
        m->type = MP_HELLO;
        NUM("version", m->u.hello.version);
    } else if (strcmp(tok[0], "HELLO_REPLY") == 0) {
        mp_hello_reply *h = &m->u.hello_reply;
        unsigned a, b, c;
        const char *fw = field(keys, nkeys, "fw");
        m->type = MP_HELLO_REPLY;
        NUM("version", h->version);
        if (!fw || sscanf(fw, "%u.%u.%u", &a, &b, &c) != 3) {
            FAIL("bad fw");
            return 0;
        }
        h->fw_major = (uint8_t)a;
        h->fw_minor = (uint8_t)b;
        h->fw_patch = (uint8_t)c;
        NUM("joints", h->joints);
        NUM("period_us", h->period_us);
        NUM("min_us", h->min_us);
        NUM("max_us", h->max_us);
        NUM("watchdog_max_ms", h->watchdog_max_ms);
    } else if (strcmp(tok[0], "CONFIG") == 0) {
        mp_config *c = &m->u.config;
        const char *v = field(keys, nkeys, "limits");
        m->type = MP_CONFIG;
        NUM("watchdog_ms", c->watchdog_ms);
        NUM("max_step_us", c->max_step_us);
        n = 0;
        while (v && *v) {
            unsigned lo, hi;
            int used;
            if (n >= (int)MP_MAX_JOINTS || sscanf(v, "%u:%u%n", &lo, &hi, &used) != 2) {
                FAIL("bad limits");
                return 0;
            }
            c->min_us[n] = (uint16_t)lo;
            c->max_us[n] = (uint16_t)hi;
            n++;
            v += used;
            if (*v == ',')
                v++;
        }
        c->joints = (uint8_t)n;
    } else if (strcmp(tok[0], "TARGET") == 0) {
        m->type = MP_TARGET;
        n = list16(field(keys, nkeys, "us"), m->u.target.us);
        if (n < 0) {
            FAIL("bad us");
            return 0;
        }
        m->u.target.joints = (uint8_t)n;
    } else if (strcmp(tok[0], "STATUS_REQ") == 0) {
        m->type = MP_STATUS_REQ;
    } else if (strcmp(tok[0], "STATUS") == 0) {
        mp_status *s = &m->u.status;
        m->type = MP_STATUS;
        NUM("reply_to", s->reply_to);
        NUM("result", s->result);
        NUM("flags", s->flags);
        NUM("last_seq", s->last_seq);
        NUM("bad_frames", s->bad_frames);
        NUM("rejected", s->rejected);
        NUM("clamped", s->clamped);
        NUM("seq_gaps", s->seq_gaps);
        NUM("watchdog_trips", s->watchdog_trips);
        NUM("time_us", s->time_us);
        n = list16(field(keys, nkeys, "us"), s->out.us);
        if (n < 0) {
            FAIL("bad us");
            return 0;
        }
        s->out.joints = (uint8_t)n;
    } else {
        FAIL("unknown type %s", tok[0]);
        return 0;
    }
    return 1;
}

/* Feeds bytes to a fresh decoder; counts accepted and rejected frames. */
static void feed(const uint8_t *b, size_t n, int *frames, int *bad, int *bad_kind_ok,
                 mp_msg *last)
{
    mp_decoder d;
    size_t i;
    mp_decoder_init(&d);
    *frames = *bad = 0;
    *bad_kind_ok = 1;
    for (i = 0; i < n; i++) {
        mp_msg m;
        enum mp_error e;
        enum mp_push r = mp_decoder_push(&d, b[i], &m, &e);
        if (r == MP_PUSH_FRAME) {
            (*frames)++;
            if (last)
                *last = m;
        } else if (r == MP_PUSH_BAD) {
            (*bad)++;
            /* Corruption must be caught by framing or CRC, never look like
             * an intact frame of an odd type or length. */
            if (e != MP_E_OVERSIZE && e != MP_E_COBS && e != MP_E_SHORT && e != MP_E_CRC)
                *bad_kind_ok = 0;
        }
    }
}

static void check_frame(const char *name, const mp_msg *m, const uint8_t *payload,
                        size_t payload_len, const uint8_t *wire, size_t wire_len)
{
    uint8_t buf[MAX_BYTES], stream[MAX_BYTES + 2];
    size_t n, i;
    int frames, bad, kind_ok, v;
    mp_msg back;

    n = mp_payload(m, buf, sizeof buf);
    if (!hex_eq(buf, n, payload, payload_len)) {
        FAIL("%s: payload differs", name);
        print_hex("built", buf, n);
        print_hex("vector", payload, payload_len);
    }
    n = mp_encode(m, buf, sizeof buf);
    if (!hex_eq(buf, n, wire, wire_len)) {
        FAIL("%s: wire bytes differ", name);
        print_hex("built", buf, n);
        print_hex("vector", wire, wire_len);
    }

    /* Decode the vector's bytes (with the leading delimiter a sender adds). */
    stream[0] = 0;
    memcpy(stream + 1, wire, wire_len);
    feed(stream, wire_len + 1, &frames, &bad, &kind_ok, &back);
    if (frames != 1 || bad != 0) {
        FAIL("%s: decoding gave %d frames, %d bad", name, frames, bad);
    } else {
        n = mp_payload(&back, buf, sizeof buf);
        if (back.type != m->type || back.seq != m->seq || !hex_eq(buf, n, payload, payload_len))
            FAIL("%s: decoded message differs", name);
    }

    /* Every single-byte corruption: 00 wire' 00. */
    for (i = 0; i < wire_len; i++) {
        for (v = 0; v < 256; v++) {
            if (v == wire[i])
                continue;
            stream[0] = 0;
            memcpy(stream + 1, wire, wire_len);
            stream[1 + i] = (uint8_t)v;
            stream[1 + wire_len] = 0;
            feed(stream, wire_len + 2, &frames, &bad, &kind_ok, NULL);
            g_corruptions++;
            if (frames != 0 || bad < 1 || !kind_ok) {
                FAIL("%s: byte %zu set to %02x: %d accepted, %d rejected%s", name, i, v, frames,
                     bad, kind_ok ? "" : " (not as corruption)");
                return;
            }
        }
    }
    /* Every truncation: the first k COBS bytes, then the delimiter. */
    for (i = 1; i + 1 < wire_len; i++) {
        stream[0] = 0;
        memcpy(stream + 1, wire, i);
        stream[1 + i] = 0;
        feed(stream, i + 2, &frames, &bad, &kind_ok, NULL);
        g_truncations++;
        if (frames != 0 || bad != 1 || !kind_ok) {
            FAIL("%s: truncated to %zu bytes: %d accepted, %d rejected", name, i, frames, bad);
            return;
        }
    }
}

/* All frames back to back, with noise between them: every frame is still
 * decoded, in order, and every non-empty noise fragment counts as bad. */
static void check_stream(void)
{
    static uint8_t stream[MAX_FRAMES * (MAX_BYTES + 48)];
    size_t n = 0;
    int i, expected_bad = 0, got = 0, bad = 0;
    uint32_t lcg = 12345u;
    mp_decoder d;
    for (i = 0; i < g_nframes; i++) {
        int k, len = (int)(lcg % 40u), in_fragment = 0;
        stream[n++] = 0;
        memcpy(stream + n, g_frames[i].wire, g_frames[i].wire_len);
        n += g_frames[i].wire_len;
        for (k = 0; k < len; k++) {
            uint8_t b;
            lcg = lcg * 1103515245u + 12345u;
            b = (uint8_t)(lcg >> 16);
            if (k % 7 == 3)
                b = 0; /* some zeros too */
            stream[n++] = b;
            if (b != 0 && !in_fragment) {
                expected_bad++;
                in_fragment = 1;
            } else if (b == 0) {
                in_fragment = 0;
            }
        }
        lcg = lcg * 1103515245u + 12345u;
    }
    stream[n++] = 0;
    mp_decoder_init(&d);
    for (i = 0; i < (int)n; i++) {
        mp_msg m;
        enum mp_error e;
        enum mp_push r = mp_decoder_push(&d, stream[i], &m, &e);
        if (r == MP_PUSH_FRAME) {
            uint8_t a[MAX_BYTES], b[MAX_BYTES];
            size_t na, nb;
            if (got >= g_nframes) {
                FAIL("stream: extra frame");
                return;
            }
            na = mp_payload(&m, a, sizeof a);
            nb = mp_payload(&g_frames[got].msg, b, sizeof b);
            if (!hex_eq(a, na, b, nb))
                FAIL("stream: frame %d (%s) differs", got, g_frames[got].name);
            got++;
        } else if (r == MP_PUSH_BAD) {
            bad++;
        }
    }
    if (got != g_nframes || bad != expected_bad)
        FAIL("stream: %d of %d frames, %d bad (expected %d)", got, g_nframes, bad, expected_bad);
}

int main(int argc, char **argv)
{
    char line[MAX_LINE];
    FILE *f;
    int crcs = 0, cobs = 0;
    if (argc != 2) {
        fprintf(stderr, "usage: test_protocol VECTORS.txt\n");
        return 2;
    }
    f = fopen(argv[1], "r");
    if (!f) {
        perror(argv[1]);
        return 2;
    }
    while (fgets(line, sizeof line, f)) {
        char *parts[3] = {0}, *p, *s = trim(line);
        int np = 0;
        g_line++;
        if (!*s || *s == '#')
            continue;
        for (p = strtok(s, "|"); p && np < 3; p = strtok(NULL, "|"))
            parts[np++] = trim(p);
        if (strncmp(parts[0], "crc32 ", 6) == 0 && np == 2) {
            const char *text = trim(parts[0] + 6);
            unsigned long want = strtoul(parts[1], NULL, 16);
            uint32_t got = mp_crc32((const uint8_t *)text, strlen(text));
            if (got != want)
                FAIL("crc32(%s) = %08lx, vector says %08lx", text, (unsigned long)got, want);
            crcs++;
        } else if (strncmp(parts[0], "cobs ", 5) == 0 && np == 2) {
            uint8_t raw[MAX_BYTES], enc[MAX_BYTES], buf[MAX_BYTES];
            int nr = parse_hex(trim(parts[0] + 5), raw, sizeof raw);
            int ne = parse_hex(parts[1], enc, sizeof enc);
            size_t n;
            int m;
            if (nr < 0 || ne < 0) {
                FAIL("bad hex");
                continue;
            }
            n = mp_cobs_encode(raw, (size_t)nr, buf, sizeof buf);
            if (!hex_eq(buf, n, enc, (size_t)ne))
                FAIL("cobs encode differs");
            m = mp_cobs_decode(enc, (size_t)ne, buf, sizeof buf);
            if (m != nr || memcmp(buf, raw, (size_t)nr) != 0)
                FAIL("cobs decode differs");
            cobs++;
        } else if (strncmp(parts[0], "frame ", 6) == 0 && np == 3) {
            char *tok[32];
            int ntok = 0, npay, nwire;
            uint8_t payload[MAX_BYTES];
            char *t;
            for (t = strtok(parts[0] + 6, " "); t && ntok < 32; t = strtok(NULL, " "))
                tok[ntok++] = t;
            if (ntok < 3 || g_nframes >= MAX_FRAMES) {
                FAIL("bad frame line");
                continue;
            }
            npay = parse_hex(parts[1], payload, sizeof payload);
            nwire = parse_hex(parts[2], g_frames[g_nframes].wire, MAX_BYTES);
            if (npay < 0 || nwire < 2) {
                FAIL("bad hex");
                continue;
            }
            snprintf(g_frames[g_nframes].name, sizeof g_frames[g_nframes].name, "%s", tok[0]);
            g_frames[g_nframes].wire_len = (size_t)nwire;
            if (!describe(tok + 1, ntok - 1, &g_frames[g_nframes].msg))
                continue;
            check_frame(tok[0], &g_frames[g_nframes].msg, payload, (size_t)npay,
                        g_frames[g_nframes].wire, (size_t)nwire);
            g_nframes++;
        } else {
            FAIL("unrecognised line");
        }
    }
    fclose(f);
    check_stream();
    if (g_nframes == 0 || crcs == 0 || cobs == 0)
        FAIL("no vectors read");
    printf("test_protocol: %d crc, %d cobs, %d frame vectors; %lu single-byte corruptions "
           "and %lu truncations rejected; %s\n",
           crcs, cobs, g_nframes, g_corruptions, g_truncations,
           g_failures ? "FAILED" : "ok");
    return g_failures ? 1 : 0;
}
