/*
 * mimic_control.c - joint limits, clamping, speed limit and link watchdog.
 *
 * Portable C99 (no hardware access): see mimic_control.h for how the
 * hardware layer drives it, and firmware/PROTOCOL.md for the behaviour it
 * promises to the host.
 */
#include "mimic_control.h"

#include <string.h>

void mc_init(mc_state *s)
{
    uint8_t j;
    memset(s, 0, sizeof *s);
    s->joints = MC_JOINTS;
    s->watchdog_ms = MC_WATCHDOG_DEFAULT_MS;
    for (j = 0; j < MP_MAX_JOINTS; j++) {
        s->min_us[j] = MC_ABS_MIN_US;
        s->max_us[j] = MC_ABS_MAX_US;
    }
}

static uint8_t flags_of(const mc_state *s)
{
    uint8_t f = 0, j;
    if (s->configured)
        f |= MP_F_CONFIGURED;
    if (s->tripped)
        f |= MP_F_WATCHDOG;
    if (s->active) {
        f |= MP_F_ACTIVE;
        for (j = 0; j < s->joints && !s->tripped; j++)
            if (s->current[j] != s->target[j])
                f |= MP_F_SLEWING;
    }
    return f;
}

static void status(const mc_state *s, uint8_t reply_to, uint16_t seq, uint8_t result,
                   uint32_t now_us, mp_msg *out)
{
    mp_status *st = &out->u.status;
    uint8_t j;
    memset(out, 0, sizeof *out);
    out->type = MP_STATUS;
    out->seq = seq;
    st->reply_to = reply_to;
    st->result = result;
    st->flags = flags_of(s);
    st->last_seq = s->last_seq;
    st->bad_frames = s->bad_frames;
    st->rejected = s->rejected;
    st->clamped = s->clamped;
    st->seq_gaps = s->seq_gaps;
    st->watchdog_trips = s->watchdog_trips;
    st->time_us = now_us;
    st->out.joints = s->joints;
    for (j = 0; j < s->joints; j++)
        st->out.us[j] = s->active ? s->current[j] : 0;
}

/* Records an accepted frame's sequence number. */
static void accept_seq(mc_state *s, uint16_t seq)
{
    if (s->have_seq && seq != (uint16_t)(s->last_seq + 1u))
        s->seq_gaps++;
    s->last_seq = seq;
    s->have_seq = 1;
}

static uint8_t config_valid(const mp_config *c)
{
    uint8_t j;
    /* The joint count is fixed by the build, so an output is never switched
     * off mid-pulse by a later CONFIG. */
    if (c->joints != MC_JOINTS)
        return 0;
    if (c->watchdog_ms < MC_WATCHDOG_MIN_MS || c->watchdog_ms > MC_WATCHDOG_MAX_MS)
        return 0;
    for (j = 0; j < c->joints; j++) {
        if (c->min_us[j] < MC_ABS_MIN_US || c->max_us[j] > MC_ABS_MAX_US ||
            c->min_us[j] > c->max_us[j])
            return 0;
    }
    return 1;
}

static uint16_t clamp16(uint16_t v, uint16_t lo, uint16_t hi)
{
    return v < lo ? lo : (v > hi ? hi : v);
}

static void apply_config(mc_state *s, const mp_config *c)
{
    uint8_t j;
    s->joints = c->joints;
    s->watchdog_ms = c->watchdog_ms;
    s->max_step_us = c->max_step_us;
    for (j = 0; j < MP_MAX_JOINTS; j++) {
        if (j < c->joints) {
            s->min_us[j] = c->min_us[j];
            s->max_us[j] = c->max_us[j];
        } else {
            s->min_us[j] = MC_ABS_MIN_US;
            s->max_us[j] = MC_ABS_MAX_US;
        }
        /* A position held from before must respect the new limits too. */
        s->target[j] = clamp16(s->target[j], s->min_us[j], s->max_us[j]);
        s->current[j] = clamp16(s->current[j], s->min_us[j], s->max_us[j]);
    }
    s->configured = 1;
}

int mc_handle(mc_state *s, const mp_msg *in, uint32_t now_us, mp_msg *reply)
{
    uint8_t j;
    switch (in->type) {
    case MP_HELLO: {
        mp_hello_reply *h = &reply->u.hello_reply;
        /* A new session: the host starts counting again. */
        s->have_seq = 0;
        accept_seq(s, in->seq);
        memset(reply, 0, sizeof *reply);
        reply->type = MP_HELLO_REPLY;
        reply->seq = in->seq;
        h->version = MP_PROTOCOL_VERSION;
        h->fw_major = MP_FW_MAJOR;
        h->fw_minor = MP_FW_MINOR;
        h->fw_patch = MP_FW_PATCH;
        h->joints = MC_JOINTS;
        h->period_us = MC_PERIOD_US;
        h->min_us = MC_ABS_MIN_US;
        h->max_us = MC_ABS_MAX_US;
        h->watchdog_max_ms = MC_WATCHDOG_MAX_MS;
        return 1;
    }
    case MP_CONFIG:
        if (!config_valid(&in->u.config)) {
            s->rejected++;
            status(s, MP_CONFIG, in->seq, MP_R_BAD_VALUE, now_us, reply);
            return 1;
        }
        apply_config(s, &in->u.config);
        accept_seq(s, in->seq);
        status(s, MP_CONFIG, in->seq, MP_OK, now_us, reply);
        return 1;
    case MP_TARGET: {
        const mp_pulses *t = &in->u.target;
        if (!s->configured) {
            s->rejected++;
            status(s, MP_TARGET, in->seq, MP_R_NOT_CONFIGURED, now_us, reply);
            return 1;
        }
        if (t->joints != s->joints) {
            s->rejected++;
            status(s, MP_TARGET, in->seq, MP_R_BAD_JOINTS, now_us, reply);
            return 1;
        }
        for (j = 0; j < s->joints; j++) {
            uint16_t v = clamp16(t->us[j], s->min_us[j], s->max_us[j]);
            if (v != t->us[j])
                s->clamped++;
            s->target[j] = v;
        }
        if (!s->active) {
            /* Where the servo is now is unknown: the first target is output
             * as it is, the speed limit applies from the second on. */
            for (j = 0; j < s->joints; j++)
                s->current[j] = s->target[j];
            s->active = 1;
        }
        s->tripped = 0;
        s->last_target_us = now_us;
        accept_seq(s, in->seq);
        status(s, MP_TARGET, in->seq, MP_OK, now_us, reply);
        return 1;
    }
    case MP_STATUS_REQ:
        accept_seq(s, in->seq);
        status(s, MP_STATUS_REQ, in->seq, MP_OK, now_us, reply);
        return 1;
    default:
        /* Device-to-host types (or anything else) sent to the device. */
        s->rejected++;
        status(s, in->type, in->seq, MP_R_UNKNOWN_TYPE, now_us, reply);
        return 1;
    }
}

int mc_bad_frame(mc_state *s, enum mp_error err, const mp_msg *msg, uint32_t now_us,
                 mp_msg *reply)
{
    if (err == MP_E_TYPE || err == MP_E_LENGTH) {
        s->rejected++;
        status(s, msg->type, msg->seq,
               err == MP_E_TYPE ? MP_R_UNKNOWN_TYPE : MP_R_BAD_LENGTH, now_us, reply);
        return 1;
    }
    s->bad_frames++;
    return 0;
}

int mc_period(mc_state *s, uint32_t now_us, uint16_t out_us[MP_MAX_JOINTS])
{
    uint8_t j;
    if (!s->active)
        return 0;
    if (!s->tripped) {
        /* Trip at the last period boundary before the deadline, so that the
         * output holds no later than watchdog_ms after the last target. */
        uint32_t since = now_us - s->last_target_us;
        if (since + MC_PERIOD_US > (uint32_t)s->watchdog_ms * 1000u) {
            s->tripped = 1;
            s->watchdog_trips++;
            s->report_pending = 1;
        }
    }
    for (j = 0; j < s->joints; j++) {
        if (!s->tripped) {
            uint16_t cur = s->current[j], tgt = s->target[j], step = s->max_step_us;
            if (step == 0 || (tgt > cur ? tgt - cur : cur - tgt) <= step)
                cur = tgt;
            else if (tgt > cur)
                cur = (uint16_t)(cur + step);
            else
                cur = (uint16_t)(cur - step);
            s->current[j] = cur;
        }
        out_us[j] = s->current[j];
    }
    return 1;
}

void mc_report(mc_state *s, uint32_t now_us, mp_msg *out)
{
    s->report_pending = 0;
    status(s, 0, s->last_seq, MP_OK, now_us, out);
}
