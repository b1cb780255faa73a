/*
 * main.c - entry point of the plain avr-gcc build (`make -C firmware`).
 * The Arduino IDE uses mimic_arm.ino instead; both call the same code.
 */
#include "mimic_firmware.h"

int main(void)
{
    mimic_setup();
    for (;;)
        mimic_loop();
}
