/*
 * mimic_protocol.c - framing (COBS + CRC-32) and message layouts.
 *
 * Portable C99, shared by the firmware and the host-side test build. Every
 * function works on caller-provided buffers: no allocation, no globals, so it
 * runs unchanged in 2 KB of AVR RAM.
 */
#include "mimic_protocol.h"

#include <string.h>

uint32_t mp_crc32(const uint8_t *data, size_t n)
{
    /* Bitwise: 8 shifts per byte is ~2.5k cycles for the longest frame on
     * the AVR and needs no 1 KB table, which would not fit in its RAM. */
    uint32_t crc = 0xFFFFFFFFul;
    size_t i;
    for (i = 0; i < n; i++) {
        uint8_t bit;
        crc ^= data[i];
        for (bit = 0; bit < 8; bit++) {
            uint32_t mask = (uint32_t)0 - (crc & 1u);
            crc = (crc >> 1) ^ (0xEDB88320ul & mask);
        }
    }
    return ~crc;
}

size_t mp_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap)
{
    size_t out = 1;   /* next free byte */
    size_t code_at = 0; /* where the current block's code byte goes */
    uint8_t code = 1;
    size_t i;
    if (cap == 0)
        return 0;
    for (i = 0; i < n; i++) {
        if (src[i] == 0) {
            dst[code_at] = code;
            code_at = out++;
            code = 1;
            if (out > cap)
                return 0;
        } else {
            if (out >= cap)
                return 0;
            dst[out++] = src[i];
            code++;
            if (code == 0xFF) {
                dst[code_at] = code;
                code_at = out++;
                code = 1;
                if (out > cap)
                    return 0;
            }
        }
    }
    dst[code_at] = code;
    return out;
}

int mp_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap)
{
    size_t in = 0, out = 0;
    while (in < n) {
        uint8_t code = src[in++];
        uint8_t k;
        if (code == 0)
            return -1;
        if ((size_t)(code - 1) > n - in)
            return -1; /* block runs past the end: truncated or corrupted */
        for (k = 1; k < code; k++) {
            if (src[in] == 0 || out >= cap)
                return -1;
            dst[out++] = src[in++];
        }
        /* A block shorter than 254 data bytes stands for a zero, except at
         * the very end of the frame. */
        if (code != 0xFF && in < n) {
            if (out >= cap)
                return -1;
            dst[out++] = 0;
        }
    }
    return (int)out;
}

static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

static void put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

static uint16_t get16(const uint8_t *p)
{
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}

static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
           ((uint32_t)p[3] << 24);
}

size_t mp_payload(const mp_msg *m, uint8_t *out, size_t cap)
{
    uint8_t b[MP_MAX_PAYLOAD];
    size_t n = 3;
    uint8_t j;
    b[0] = m->type;
    put16(b + 1, m->seq);
    switch (m->type) {
    case MP_HELLO:
        b[n++] = m->u.hello.version;
        break;
    case MP_HELLO_REPLY: {
        const mp_hello_reply *h = &m->u.hello_reply;
        b[n++] = h->version;
        b[n++] = h->fw_major;
        b[n++] = h->fw_minor;
        b[n++] = h->fw_patch;
        b[n++] = h->joints;
        put16(b + n, h->period_us);
        put16(b + n + 2, h->min_us);
        put16(b + n + 4, h->max_us);
        put16(b + n + 6, h->watchdog_max_ms);
        n += 8;
        break;
    }
    case MP_CONFIG: {
        const mp_config *c = &m->u.config;
        if (c->joints < 1 || c->joints > MP_MAX_JOINTS)
            return 0;
        b[n++] = c->joints;
        put16(b + n, c->watchdog_ms);
        put16(b + n + 2, c->max_step_us);
        n += 4;
        for (j = 0; j < c->joints; j++) {
            put16(b + n, c->min_us[j]);
            put16(b + n + 2, c->max_us[j]);
            n += 4;
        }
        break;
    }
    case MP_TARGET: {
        const mp_pulses *t = &m->u.target;
        if (t->joints < 1 || t->joints > MP_MAX_JOINTS)
            return 0;
        for (j = 0; j < t->joints; j++) {
            put16(b + n, t->us[j]);
            n += 2;
        }
        break;
    }
    case MP_STATUS_REQ:
        break;
    case MP_STATUS: {
        const mp_status *s = &m->u.status;
        if (s->out.joints > MP_MAX_JOINTS)
            return 0;
        b[n++] = s->reply_to;
        b[n++] = s->result;
        b[n++] = s->flags;
        b[n++] = s->out.joints;
        put16(b + n, s->last_seq);
        put16(b + n + 2, s->bad_frames);
        put16(b + n + 4, s->rejected);
        put16(b + n + 6, s->clamped);
        put16(b + n + 8, s->seq_gaps);
        put16(b + n + 10, s->watchdog_trips);
        put32(b + n + 12, s->time_us);
        n += 16;
        for (j = 0; j < s->out.joints; j++) {
            put16(b + n, s->out.us[j]);
            n += 2;
        }
        break;
    }
    default:
        return 0;
    }
    if (n > cap)
        return 0;
    memcpy(out, b, n);
    return n;
}

enum mp_error mp_parse(const uint8_t *p, size_t n, mp_msg *m)
{
    size_t body;
    uint8_t j;
    if (n < 3)
        return MP_E_SHORT;
    body = n - 3;
    memset(m, 0, sizeof *m);
    m->type = p[0];
    m->seq = get16(p + 1);
    p += 3;
    switch (m->type) {
    case MP_HELLO:
        if (body != 1)
            return MP_E_LENGTH;
        m->u.hello.version = p[0];
        return MP_E_NONE;
    case MP_HELLO_REPLY: {
        mp_hello_reply *h = &m->u.hello_reply;
        if (body != 13)
            return MP_E_LENGTH;
        h->version = p[0];
        h->fw_major = p[1];
        h->fw_minor = p[2];
        h->fw_patch = p[3];
        h->joints = p[4];
        h->period_us = get16(p + 5);
        h->min_us = get16(p + 7);
        h->max_us = get16(p + 9);
        h->watchdog_max_ms = get16(p + 11);
        return MP_E_NONE;
    }
    case MP_CONFIG: {
        mp_config *c = &m->u.config;
        if (body < 5)
            return MP_E_LENGTH;
        c->joints = p[0];
        if (c->joints < 1 || c->joints > MP_MAX_JOINTS || body != 5u + 4u * c->joints)
            return MP_E_LENGTH;
        c->watchdog_ms = get16(p + 1);
        c->max_step_us = get16(p + 3);
        for (j = 0; j < c->joints; j++) {
            c->min_us[j] = get16(p + 5 + 4 * j);
            c->max_us[j] = get16(p + 7 + 4 * j);
        }
        return MP_E_NONE;
    }
    case MP_TARGET: {
        mp_pulses *t = &m->u.target;
        if (body < 2 || body > 2 * MP_MAX_JOINTS || (body & 1u))
            return MP_E_LENGTH;
        t->joints = (uint8_t)(body / 2);
        for (j = 0; j < t->joints; j++)
            t->us[j] = get16(p + 2 * j);
        return MP_E_NONE;
    }
    case MP_STATUS_REQ:
        return body == 0 ? MP_E_NONE : MP_E_LENGTH;
    case MP_STATUS: {
        mp_status *s = &m->u.status;
        if (body < 20)
            return MP_E_LENGTH;
        s->reply_to = p[0];
        s->result = p[1];
        s->flags = p[2];
        s->out.joints = p[3];
        if (s->out.joints > MP_MAX_JOINTS || body != 20u + 2u * s->out.joints)
            return MP_E_LENGTH;
        s->last_seq = get16(p + 4);
        s->bad_frames = get16(p + 6);
        s->rejected = get16(p + 8);
        s->clamped = get16(p + 10);
        s->seq_gaps = get16(p + 12);
        s->watchdog_trips = get16(p + 14);
        s->time_us = get32(p + 16);
        for (j = 0; j < s->out.joints; j++)
            s->out.us[j] = get16(p + 20 + 2 * j);
        return MP_E_NONE;
    }
    default:
        return MP_E_TYPE;
    }
}

size_t mp_encode(const mp_msg *m, uint8_t *out, size_t cap)
{
    uint8_t raw[MP_MAX_DECODED];
    size_t n = mp_payload(m, raw, MP_MAX_PAYLOAD);
    size_t e;
    uint32_t crc;
    if (n == 0)
        return 0;
    crc = mp_crc32(raw, n);
    put32(raw + n, crc);
    n += 4;
    if (cap < 1)
        return 0;
    e = mp_cobs_encode(raw, n, out, cap - 1);
    if (e == 0)
        return 0;
    out[e] = 0;
    return e + 1;
}

void mp_decoder_init(mp_decoder *d)
{
    d->len = 0;
    d->overflow = 0;
    d->poisoned = 0;
}

void mp_decoder_poison(mp_decoder *d)
{
    d->poisoned = 1;
}

enum mp_push mp_decoder_push(mp_decoder *d, uint8_t byte, mp_msg *msg,
                             enum mp_error *err)
{
    uint8_t raw[MP_MAX_DECODED];
    int n;
    enum mp_error e;
    if (byte != 0) {
        if (d->len < sizeof d->buf)
            d->buf[d->len++] = byte;
        else
            d->overflow = 1;
        return MP_PUSH_NONE;
    }
    /* Delimiter: a frame (possibly empty) ends here. */
    if (d->len == 0 && !d->overflow && !d->poisoned)
        return MP_PUSH_NONE; /* empty frame: resync padding, not an error */
    if (d->overflow) {
        e = MP_E_OVERSIZE;
        goto bad;
    }
    if (d->poisoned) {
        e = MP_E_CRC; /* bytes were lost; the CRC could not match */
        goto bad;
    }
    n = mp_cobs_decode(d->buf, d->len, raw, sizeof raw);
    if (n < 0) {
        e = MP_E_COBS;
        goto bad;
    }
    if ((size_t)n < MP_MIN_DECODED) {
        e = MP_E_SHORT;
        goto bad;
    }
    if (mp_crc32(raw, (size_t)n - 4) != get32(raw + n - 4)) {
        e = MP_E_CRC;
        goto bad;
    }
    e = mp_parse(raw, (size_t)n - 4, msg);
    if (e != MP_E_NONE) {
        /* Intact but not understood: the caller can still answer it, since
         * type and seq are trustworthy after the CRC check. */
        msg->type = raw[0];
        msg->seq = get16(raw + 1);
        goto bad;
    }
    mp_decoder_init(d);
    *err = MP_E_NONE;
    return MP_PUSH_FRAME;
bad:
    mp_decoder_init(d);
    *err = e;
    return MP_PUSH_BAD;
}
