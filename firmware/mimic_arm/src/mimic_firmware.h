/*
 * mimic_firmware.h - entry points of the mimic arm firmware.
 *
 * The Arduino sketch (mimic_arm.ino) calls these from setup() and loop();
 * the plain avr-gcc build (firmware/avr/main.c) from its own main().
 */
#ifndef MIMIC_FIRMWARE_H
#define MIMIC_FIRMWARE_H

#ifdef __cplusplus
extern "C" {
#endif

/* Configures Timer1 (50 Hz PWM on OC1A/OC1B = pins 9/10), the UART and the
 * sleep mode, then enables interrupts. Outputs stay low until the first
 * TARGET arrives. */
void mimic_setup(void);

/* Processes received bytes and pending reports, then sleeps until the next
 * interrupt. Call it forever. */
void mimic_loop(void);

#ifdef __cplusplus
}
#endif

#endif /* MIMIC_FIRMWARE_H */
