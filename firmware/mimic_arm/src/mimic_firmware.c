/*
 * mimic_firmware.c - the ATmega328P hardware layer of the mimic arm.
 *
 * Servo pulses come from Timer1 in fast PWM mode 14 (TOP = ICR1): with the
 * /8 prescaler the counter ticks every 0.5 us at 16 MHz, ICR1 = 39999 gives
 * a 20 ms (50 Hz) period, and OC1A (Arduino pin 9, PB1) / OC1B (pin 10, PB2)
 * go high at BOTTOM and low when the counter passes OCR1x. The pulse width is
 * therefore exactly (OCR1x + 1) ticks, set in hardware: no interrupt latency
 * can make it jitter. OCR1x is double-buffered and latched at BOTTOM, so the
 * value written in the overflow interrupt is output from the next period on,
 * for both joints together.
 *
 * The UART (115200 8N1 by default) is interrupt-driven on both sides, with
 * ring buffers; the main loop decodes frames and sleeps when idle.
 *
 * Only compiled for AVR targets: the host-side test build compiles the
 * portable protocol and control files and skips this one.
 */
#ifdef __AVR__

#include "mimic_firmware.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <util/atomic.h>

#include "mimic_control.h"
#include "mimic_protocol.h"

#ifndef F_CPU
#error "F_CPU must be defined (16000000UL on an Uno or Nano)"
#endif
#ifndef MIMIC_BAUD
#define MIMIC_BAUD 115200UL
#endif

#define TICKS_PER_US (F_CPU / 8UL / 1000000UL)
#define PWM_TOP ((uint16_t)(F_CPU / 8UL / (1000000UL / MC_PERIOD_US) - 1UL))

#if F_CPU % 2000000UL != 0
#error "F_CPU must be a multiple of 2 MHz for whole-tick pulse widths"
#endif

#define RX_SIZE 128u /* power of two */
#define TX_SIZE 128u

static mc_state g_state;          /* shared with the Timer1 interrupt */
static volatile uint32_t g_periods; /* PWM periods since start */

static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
/* A received byte was lost (overrun, framing error, full ring): the frame
 * being received at ring position rx_lost_at must be rejected. */
static volatile uint8_t rx_lost, rx_lost_at;

static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head, tx_tail;

static mp_decoder g_decoder;

/* Microseconds since start (wraps after ~71 minutes). */
static uint32_t now_us(void)
{
    uint32_t p;
    uint16_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        p = g_periods;
        t = TCNT1;
        /* An overflow that happened since interrupts were disabled. */
        if ((TIFR1 & _BV(TOV1)) && t < PWM_TOP / 2u)
            p++;
    }
    return p * MC_PERIOD_US + t / TICKS_PER_US;
}

static uint16_t ocr_of(uint16_t us)
{
    /* High from BOTTOM through OCR inclusive: OCR + 1 ticks. */
    return (uint16_t)(us * TICKS_PER_US - 1u);
}

ISR(TIMER1_OVF_vect)
{
    uint16_t out[MP_MAX_JOINTS];
    uint32_t now;
    g_periods++;
    now = g_periods * MC_PERIOD_US;
    if (mc_period(&g_state, now, out)) {
        uint16_t a = ocr_of(out[0]), b = ocr_of(out[1]);
        if (OCR1A != a)
            OCR1A = a;
        if (OCR1B != b)
            OCR1B = b;
        /* First activation: connect the pins now, just after BOTTOM, so the
         * first pulse the servos see is a whole one. */
        if (!(TCCR1A & _BV(COM1A1)))
            TCCR1A |= _BV(COM1A1) | _BV(COM1B1);
    }
}

ISR(USART_RX_vect)
{
    uint8_t st = UCSR0A;
    uint8_t b = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1u) & (RX_SIZE - 1u));
    if ((st & (_BV(FE0) | _BV(DOR0))) || next == rx_tail) {
        if (!rx_lost) {
            rx_lost = 1;
            rx_lost_at = rx_head;
        }
        if (next == rx_tail)
            return;
        /* A framing error still delivers a byte; keep it so frame
         * boundaries stay where they were, the frame is rejected anyway. */
    }
    rx_buf[rx_head] = b;
    rx_head = next;
}

ISR(USART_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1u) & (TX_SIZE - 1u));
}

static void tx_put(uint8_t b)
{
    uint8_t next = (uint8_t)((tx_head + 1u) & (TX_SIZE - 1u));
    while (next == tx_tail) {
        /* Ring full: the UDRE interrupt drains it (87 us per byte). */
    }
    tx_buf[tx_head] = b;
    tx_head = next;
    UCSR0B |= _BV(UDRIE0);
}

static void send(const mp_msg *m)
{
    uint8_t frame[MP_MAX_ENCODED + 1];
    uint8_t n = (uint8_t)mp_encode(m, frame, sizeof frame);
    uint8_t i;
    if (n == 0)
        return;
    tx_put(0); /* leading delimiter: resyncs the host after line noise */
    for (i = 0; i < n; i++)
        tx_put(frame[i]);
}

void mimic_setup(void)
{
    cli();
    mc_init(&g_state);
    mp_decoder_init(&g_decoder);

    /* Pins 9/10 low outputs; the compare units take them over on the first
     * target (see the overflow interrupt). */
    PORTB &= (uint8_t)~(_BV(PORTB1) | _BV(PORTB2));
    DDRB |= _BV(DDB1) | _BV(DDB2);

    /* Timer1: fast PWM, TOP = ICR1 (mode 14), clk/8. */
    TCCR1B = 0;
    TCCR1A = _BV(WGM11);
    ICR1 = PWM_TOP;
    OCR1A = ocr_of(1500);
    OCR1B = ocr_of(1500);
    TCNT1 = 0;
    TIFR1 = _BV(TOV1);
    TIMSK1 = _BV(TOIE1);
    TCCR1B = _BV(WGM13) | _BV(WGM12) | _BV(CS11);

    /* UART: double speed (2.1 % error at 115200 from 16 MHz), 8N1. */
    UCSR0A = _BV(U2X0);
    UBRR0 = (uint16_t)((F_CPU + 4UL * MIMIC_BAUD) / (8UL * MIMIC_BAUD) - 1UL);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXCIE0) | _BV(RXEN0) | _BV(TXEN0);

    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
}

static void handle_byte(uint8_t b, uint8_t pos)
{
    mp_msg msg, reply;
    enum mp_error err;
    enum mp_push r;
    int answer = 0;
    uint8_t lost = 0;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        if (rx_lost && rx_lost_at == pos) {
            rx_lost = 0;
            lost = 1;
        }
    }
    if (lost)
        mp_decoder_poison(&g_decoder);
    r = mp_decoder_push(&g_decoder, b, &msg, &err);
    if (r == MP_PUSH_NONE)
        return;
    {
        uint32_t t = now_us();
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
        {
            if (r == MP_PUSH_FRAME)
                answer = mc_handle(&g_state, &msg, t, &reply);
            else
                answer = mc_bad_frame(&g_state, err, &msg, t, &reply);
        }
    }
    if (answer)
        send(&reply);
}

void mimic_loop(void)
{
    mp_msg report;
    uint8_t pending = 0;

    while (rx_tail != rx_head) {
        uint8_t pos = rx_tail;
        uint8_t b = rx_buf[pos];
        rx_tail = (uint8_t)((pos + 1u) & (RX_SIZE - 1u));
        handle_byte(b, pos);
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        if (g_state.report_pending) {
            mc_report(&g_state, now_us(), &report);
            pending = 1;
        }
    }
    if (pending)
        send(&report);

    /* Sleep until the next interrupt unless something arrived meanwhile.
     * SEI takes effect after the next instruction, so an interrupt between
     * the check and SLEEP still wakes the CPU. */
    cli();
    if (rx_tail == rx_head && !g_state.report_pending) {
        sleep_enable();
        sei();
        sleep_cpu();
        sleep_disable();
    }
    sei();
}

#endif /* __AVR__ */
