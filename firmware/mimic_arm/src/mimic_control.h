/*
 * mimic_control.h - what the arm does with the messages it receives.
 *
 * The servo logic (joint limits, clamping, the speed limit, the link
 * watchdog, the counters reported in STATUS) is kept apart from the hardware
 * so that the host-side test build can drive it with a fake clock. The
 * hardware layer (mimic_hw_avr.c) only has to call:
 *
 *   mc_handle()     for every valid frame (from the main loop),
 *   mc_bad_frame()  for every corrupted one,
 *   mc_period()     once per PWM period, to get the pulses to output next.
 *
 * On the AVR, mc_period() runs in the Timer1 overflow interrupt, so the main
 * loop calls mc_handle() with interrupts disabled (it takes a few tens of
 * microseconds).
 */
#ifndef MIMIC_CONTROL_H
#define MIMIC_CONTROL_H

#include "mimic_protocol.h"

#ifdef __cplusplus
extern "C" {
#endif

/* PWM period of the hobby-servo signal: 50 Hz. */
#define MC_PERIOD_US 20000u
/* Pulse widths CONFIG may allow (µs). Typical servos use 500..2500; some
 * go a little further. */
#define MC_ABS_MIN_US 400u
#define MC_ABS_MAX_US 2600u
/* Watchdog range accepted by CONFIG (ms); the default before any CONFIG. */
#define MC_WATCHDOG_MIN_MS 40u
#define MC_WATCHDOG_MAX_MS 10000u
#define MC_WATCHDOG_DEFAULT_MS 250u

/* Joints this build drives (the 328P has two Timer1 compare outputs). */
#ifndef MC_JOINTS
#define MC_JOINTS 2u
#endif

typedef struct {
    /* configuration (CONFIG) */
    uint8_t configured;
    uint8_t joints;
    uint16_t watchdog_ms;
    uint16_t max_step_us;
    uint16_t min_us[MP_MAX_JOINTS];
    uint16_t max_us[MP_MAX_JOINTS];

    /* motion */
    uint8_t active;  /* a target was received: pulses are output */
    uint8_t tripped; /* watchdog: holding, ignoring the slew until a TARGET */
    uint16_t target[MP_MAX_JOINTS];
    uint16_t current[MP_MAX_JOINTS];
    uint32_t last_target_us;

    /* bookkeeping for STATUS */
    uint16_t last_seq;
    uint8_t have_seq;
    uint16_t bad_frames;
    uint16_t rejected;
    uint16_t clamped;
    uint16_t seq_gaps;
    uint16_t watchdog_trips;
    uint8_t report_pending; /* an unsolicited STATUS should be sent */
} mc_state;

void mc_init(mc_state *s);

/* Handles one valid message received at now_us. Fills *reply and returns 1
 * if the message is answered (every host request is), 0 otherwise. */
int mc_handle(mc_state *s, const mp_msg *in, uint32_t now_us, mp_msg *reply);

/* Handles a frame that failed to decode. err is from mp_decoder_push; for
 * MP_E_TYPE / MP_E_LENGTH (intact but not understood) msg holds its type and
 * seq and a NAK is written to *reply (returns 1); corrupted frames are only
 * counted (returns 0) since nothing in them can be trusted. */
int mc_bad_frame(mc_state *s, enum mp_error err, const mp_msg *msg, uint32_t now_us,
                 mp_msg *reply);

/* One PWM period boundary at now_us: checks the watchdog, advances the
 * speed-limited output, and writes the pulses for the coming period to
 * out_us. Returns 1 if pulses should be output, 0 while inactive. */
int mc_period(mc_state *s, uint32_t now_us, uint16_t out_us[MP_MAX_JOINTS]);

/* Fills an unsolicited STATUS (reply_to 0) and clears report_pending. */
void mc_report(mc_state *s, uint32_t now_us, mp_msg *out);

#ifdef __cplusplus
}
#endif

#endif /* MIMIC_CONTROL_H */
