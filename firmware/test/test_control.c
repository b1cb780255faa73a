/*
 * test_control.c - the firmware's servo logic (mimic_control.c) on the
 * host, with a fake clock: configuration checks, clamping, the speed limit,
 * the link watchdog and the STATUS counters.
 *
 *   cc -std=c99 -Imimic_arm/src test/test_control.c \
 *      mimic_arm/src/mimic_protocol.c mimic_arm/src/mimic_control.c
 *
 * Exits 0 when every check passes, 1 otherwise.
 */
#include <stdio.h>
#include <string.h>

#include "mimic_control.h"

static int g_failures, g_checks;

#define CHECK(cond, ...)                                                                   \
    do {                                                                                   \
        g_checks++;                                                                        \
        if (!(cond)) {                                                                     \
            fprintf(stderr, "test_control:%d: %s: ", __LINE__, #cond);                     \
            fprintf(stderr, __VA_ARGS__);                                                  \
            fputc('\n', stderr);                                                           \
            g_failures++;                                                                  \
        }                                                                                  \
    } while (0)

static mp_msg config(uint16_t seq, uint16_t wd, uint16_t step, uint16_t lo0, uint16_t hi0,
                     uint16_t lo1, uint16_t hi1)
{
    mp_msg m;
    memset(&m, 0, sizeof m);
    m.type = MP_CONFIG;
    m.seq = seq;
    m.u.config.joints = 2;
    m.u.config.watchdog_ms = wd;
    m.u.config.max_step_us = step;
    m.u.config.min_us[0] = lo0;
    m.u.config.max_us[0] = hi0;
    m.u.config.min_us[1] = lo1;
    m.u.config.max_us[1] = hi1;
    return m;
}

static mp_msg target(uint16_t seq, uint16_t a, uint16_t b)
{
    mp_msg m;
    memset(&m, 0, sizeof m);
    m.type = MP_TARGET;
    m.seq = seq;
    m.u.target.joints = 2;
    m.u.target.us[0] = a;
    m.u.target.us[1] = b;
    return m;
}

static mp_msg simple(uint8_t type, uint16_t seq)
{
    mp_msg m;
    memset(&m, 0, sizeof m);
    m.type = type;
    m.seq = seq;
    if (type == MP_HELLO)
        m.u.hello.version = MP_PROTOCOL_VERSION;
    return m;
}

static void test_hello(void)
{
    mc_state s;
    mp_msg in = simple(MP_HELLO, 9), r;
    mc_init(&s);
    CHECK(mc_handle(&s, &in, 0, &r) == 1, "hello is answered");
    CHECK(r.type == MP_HELLO_REPLY && r.seq == 9, "type %02x seq %u", r.type, r.seq);
    CHECK(r.u.hello_reply.version == MP_PROTOCOL_VERSION, "version");
    CHECK(r.u.hello_reply.joints == MC_JOINTS, "joints");
    CHECK(r.u.hello_reply.period_us == 20000, "period");
    CHECK(r.u.hello_reply.min_us == MC_ABS_MIN_US && r.u.hello_reply.max_us == MC_ABS_MAX_US,
          "bounds");
}

static void test_config_validation(void)
{
    mc_state s;
    mp_msg r, in;
    mc_init(&s);
    in = target(1, 1500, 1500);
    mc_handle(&s, &in, 0, &r);
    CHECK(r.type == MP_STATUS && r.u.status.result == MP_R_NOT_CONFIGURED,
          "target before config refused: %u", r.u.status.result);
    CHECK(!s.active && r.u.status.rejected == 1, "not acted on");

    {
        mp_msg bad[5];
        int i;
        bad[0] = config(2, 250, 0, 300, 2000, 500, 2500); /* below the absolute minimum */
        bad[1] = config(2, 250, 0, 500, 2000, 500, 2700); /* above the absolute maximum */
        bad[2] = config(2, 250, 0, 2000, 1000, 500, 2500); /* inverted */
        bad[3] = config(2, 10, 0, 500, 2000, 500, 2500);   /* watchdog too short */
        bad[4] = config(2, 250, 0, 500, 2000, 500, 2500);
        bad[4].u.config.joints = 1; /* this build drives two joints */
        for (i = 0; i < 5; i++) {
            mc_handle(&s, &bad[i], 0, &r);
            CHECK(r.u.status.result == MP_R_BAD_VALUE && !s.configured, "bad config %d", i);
        }
    }
    in = config(3, 250, 0, 500, 1889, 500, 2500);
    mc_handle(&s, &in, 0, &r);
    CHECK(r.u.status.result == MP_OK && (r.u.status.flags & MP_F_CONFIGURED), "config ok");
    CHECK(r.u.status.reply_to == MP_CONFIG && r.seq == 3 && r.u.status.last_seq == 3, "ack");
}

static void test_target_and_clamp(void)
{
    mc_state s;
    mp_msg r, in;
    uint16_t out[MP_MAX_JOINTS];
    mc_init(&s);
    in = config(1, 250, 0, 500, 1889, 500, 2500);
    mc_handle(&s, &in, 0, &r);
    CHECK(mc_period(&s, 20000, out) == 0, "inactive before the first target");
    in = target(2, 1200, 1800);
    mc_handle(&s, &in, 25000, &r);
    CHECK(r.u.status.result == MP_OK && (r.u.status.flags & MP_F_ACTIVE), "accepted");
    CHECK(r.u.status.out.us[0] == 1200 && r.u.status.out.us[1] == 1800, "reported");
    CHECK(mc_period(&s, 40000, out) == 1 && out[0] == 1200 && out[1] == 1800, "output %u %u",
          out[0], out[1]);
    in = target(3, 2000, 100);
    mc_handle(&s, &in, 50000, &r);
    CHECK(r.u.status.clamped == 2, "two values clamped: %u", r.u.status.clamped);
    mc_period(&s, 60000, out);
    CHECK(out[0] == 1889 && out[1] == 500, "clamped output %u %u", out[0], out[1]);
    in = target(4, 7, 7);
    in.u.target.joints = 1;
    mc_handle(&s, &in, 60000, &r);
    CHECK(r.u.status.result == MP_R_BAD_JOINTS, "joint count");
    mc_period(&s, 80000, out);
    CHECK(out[0] == 1889 && out[1] == 500, "refused target not acted on");
    /* A narrower CONFIG re-clamps the held position. */
    in = config(5, 250, 0, 600, 1500, 600, 1500);
    mc_handle(&s, &in, 85000, &r);
    mc_period(&s, 100000, out);
    CHECK(out[0] == 1500 && out[1] == 600, "re-clamped %u %u", out[0], out[1]);
}

static void test_speed_limit(void)
{
    mc_state s;
    mp_msg r, in;
    uint16_t out[MP_MAX_JOINTS];
    uint32_t t = 0;
    int k;
    mc_init(&s);
    in = config(1, 1000, 10, 500, 2500, 500, 2500);
    mc_handle(&s, &in, 0, &r);
    in = target(2, 1000, 2000);
    mc_handle(&s, &in, 0, &r);
    CHECK(mc_period(&s, t += 20000, out) && out[0] == 1000 && out[1] == 2000,
          "first target jumps (servo position unknown)");
    in = target(3, 1035, 1975);
    mc_handle(&s, &in, t + 100, &r);
    for (k = 1; k <= 4; k++) {
        mc_period(&s, t += 20000, out);
        CHECK(out[0] == (k < 4 ? 1000 + 10 * k : 1035), "step %d: %u", k, out[0]);
        CHECK(out[1] == (k < 3 ? 2000 - 10 * k : 1975), "step %d: %u", k, out[1]);
    }
    mc_report(&s, t, &r);
    CHECK(!(r.u.status.flags & MP_F_SLEWING), "done slewing");
}

static void test_watchdog(void)
{
    mc_state s;
    mp_msg r, in;
    uint16_t out[MP_MAX_JOINTS], held = 0;
    uint32_t t0 = 4294000000u; /* the clock wraps during this test */
    uint32_t t = t0, last = t0 + 7000, tripped_at = 0;
    int k;
    mc_init(&s);
    in = config(1, 250, 5, 500, 2500, 500, 2500);
    mc_handle(&s, &in, t, &r);
    in = target(2, 1000, 1000);
    mc_handle(&s, &in, t, &r);
    in = target(3, 2000, 1000); /* a long slew: 200 periods at 5 us */
    mc_handle(&s, &in, last, &r);
    for (k = 1; k <= 40; k++) {
        int was = s.tripped;
        t += 20000;
        mc_period(&s, t, out);
        if (!was && s.tripped) {
            tripped_at = t;
            held = out[0];
        }
        if (s.tripped)
            CHECK(out[0] == held, "holding at %u, output %u", held, out[0]);
    }
    CHECK(tripped_at != 0, "watchdog tripped");
    CHECK((uint32_t)(tripped_at - last) <= 250000u && (uint32_t)(tripped_at - last) > 230000u,
          "tripped %lu us after the last target",
          (unsigned long)(uint32_t)(tripped_at - last));
    CHECK(held > 1000 && held < 1100, "froze mid-slew at %u", held);
    CHECK(s.report_pending, "trip is reported");
    mc_report(&s, t, &r);
    CHECK(r.u.status.reply_to == 0 && (r.u.status.flags & MP_F_WATCHDOG) &&
              r.u.status.watchdog_trips == 1 && !s.report_pending,
          "report");
    CHECK(!(r.u.status.flags & MP_F_SLEWING), "holding is not slewing");
    /* Resume: the next target clears the watchdog and motion continues. */
    in = target(4, 2000, 1000);
    mc_handle(&s, &in, t + 1000, &r);
    CHECK(!(r.u.status.flags & MP_F_WATCHDOG), "cleared");
    mc_period(&s, t += 20000, out);
    CHECK(out[0] == held + 5, "moving again: %u", out[0]);
    /* Frames at 30 fps never trip it. */
    for (k = 0; k < 300; k++) {
        uint32_t frame_t = t + 33333u * (uint32_t)k;
        in = target((uint16_t)(5 + k), 1500, 1500);
        mc_handle(&s, &in, frame_t, &r);
        mc_period(&s, frame_t + 20000, out);
        mc_period(&s, frame_t + 33000, out);
    }
    CHECK(s.watchdog_trips == 1, "no trip at 30 fps: %u", s.watchdog_trips);
}

static void test_counters(void)
{
    mc_state s;
    mp_msg r, in, nak;
    mc_init(&s);
    in = simple(MP_HELLO, 10);
    mc_handle(&s, &in, 0, &r);
    in = simple(MP_STATUS_REQ, 11);
    mc_handle(&s, &in, 0, &r);
    CHECK(r.u.status.seq_gaps == 0 && r.u.status.last_seq == 11, "in order");
    in = simple(MP_STATUS_REQ, 14);
    mc_handle(&s, &in, 0, &r);
    CHECK(r.u.status.seq_gaps == 1 && r.u.status.last_seq == 14, "gap counted");
    CHECK(mc_bad_frame(&s, MP_E_CRC, &in, 0, &r) == 0, "corruption not answered");
    CHECK(mc_bad_frame(&s, MP_E_COBS, &in, 0, &r) == 0, "corruption not answered");
    nak = simple(0x55, 15);
    CHECK(mc_bad_frame(&s, MP_E_TYPE, &nak, 0, &r) == 1, "unknown type answered");
    CHECK(r.u.status.result == MP_R_UNKNOWN_TYPE && r.u.status.reply_to == 0x55 && r.seq == 15,
          "nak");
    CHECK(r.u.status.bad_frames == 2 && r.u.status.rejected == 1, "bad %u rejected %u",
          r.u.status.bad_frames, r.u.status.rejected);
    in = simple(MP_STATUS, 16); /* a device-to-host type sent to the device */
    mc_handle(&s, &in, 0, &r);
    CHECK(r.u.status.result == MP_R_UNKNOWN_TYPE, "status to device refused");
    /* A new HELLO starts a new session: no gap for its seq. */
    in = simple(MP_HELLO, 1);
    mc_handle(&s, &in, 0, &r);
    in = simple(MP_STATUS_REQ, 2);
    mc_handle(&s, &in, 0, &r);
    CHECK(r.u.status.seq_gaps == 1, "gaps %u", r.u.status.seq_gaps);
}

int main(void)
{
    test_hello();
    test_config_validation();
    test_target_and_clamp();
    test_speed_limit();
    test_watchdog();
    test_counters();
    printf("test_control: %d checks, %d failed; %s\n", g_checks, g_failures,
           g_failures ? "FAILED" : "ok");
    return g_failures ? 1 : 0;
}
