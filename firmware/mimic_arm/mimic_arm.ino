// mimic_arm.ino - the mimic arm firmware as an Arduino sketch.
//
// Open this file in the Arduino IDE, choose "Arduino Uno" (or Nano,
// ATmega328P) and upload. Connect the shoulder servo's signal wire to pin 9
// and the elbow servo's to pin 10; power the servos from their own 5-6 V
// supply and join its ground to the Arduino's.
//
// Everything lives in src/ (compiled by the IDE automatically), shared with
// the plain avr-gcc build (`make -C firmware`) and the host-side tests. The
// sketch uses no Arduino library: Timer1 drives the pins in hardware and the
// UART is programmed directly, so do not use Serial or analogWrite on pins
// 9/10 here. The protocol is described in firmware/PROTOCOL.md.

#include "src/mimic_firmware.h"

void setup() {
  mimic_setup();
}

void loop() {
  mimic_loop();
}
