/*
 * mimic_protocol.h - the binary serial protocol between the mimic host and
 * the arm firmware (see firmware/PROTOCOL.md for the byte-level description).
 *
 * This header and mimic_protocol.c are plain C99 with no hardware
 * dependency: the firmware (avr-gcc or the Arduino IDE) and the host-side
 * test build (the system gcc, firmware/test/) compile exactly the same code,
 * so the parser that runs on the chip is the one the test vectors check.
 *
 * A frame on the wire is   0x00  COBS(payload || crc32le(payload))  0x00
 * where payload = type (1 byte), seq (u16 LE), body (type-specific, LE).
 */
#ifndef MIMIC_PROTOCOL_H
#define MIMIC_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Version of the message layouts; host and firmware must agree exactly. */
#define MP_PROTOCOL_VERSION 1u

/* Firmware release reported by HELLO_REPLY. */
#define MP_FW_MAJOR 1u
#define MP_FW_MINOR 0u
#define MP_FW_PATCH 0u

/* Joints a message can carry. The ATmega328P build drives 2 (OC1A/OC1B). */
#define MP_MAX_JOINTS 4u

/* Largest payload (type + seq + body, without the CRC) of any message. */
#define MP_MAX_PAYLOAD 32u
/* Payload plus CRC: what COBS encodes. */
#define MP_MAX_DECODED (MP_MAX_PAYLOAD + 4u)
/* COBS adds one code byte per started 254-byte block; plus the delimiter. */
#define MP_MAX_ENCODED (MP_MAX_DECODED + 1u)
#define MP_MAX_WIRE (MP_MAX_ENCODED + 2u) /* with leading and trailing 0x00 */

/* Smallest valid decoded frame: type, seq, CRC. */
#define MP_MIN_DECODED 7u

/* Message types. Host -> device below 0x80, device -> host from 0x80. */
enum mp_type {
    MP_HELLO = 0x01,
    MP_CONFIG = 0x02,
    MP_TARGET = 0x03,
    MP_STATUS_REQ = 0x04,
    MP_HELLO_REPLY = 0x81,
    MP_STATUS = 0x82
};

/* Result codes carried by STATUS (answer to the request named in reply_to). */
enum mp_result {
    MP_OK = 0,
    MP_R_UNKNOWN_TYPE = 1, /* well-formed frame of a type the device does not know */
    MP_R_BAD_LENGTH = 2,   /* body length wrong for the type */
    MP_R_BAD_VALUE = 3,    /* CONFIG value out of range (see PROTOCOL.md) */
    MP_R_NOT_CONFIGURED = 4, /* TARGET before any CONFIG */
    MP_R_BAD_JOINTS = 5    /* TARGET joint count differs from the configured one */
};

/* STATUS flags. */
#define MP_F_CONFIGURED 0x01u /* joint limits received */
#define MP_F_WATCHDOG 0x02u   /* watchdog tripped: holding the last position */
#define MP_F_ACTIVE 0x04u     /* pulses are being output */
#define MP_F_SLEWING 0x08u    /* speed limit: output still moving to the target */

/* Why a frame was rejected before it could be parsed as a message. */
enum mp_error {
    MP_E_NONE = 0,
    MP_E_OVERSIZE = 1, /* more bytes than any frame can have before a 0x00 */
    MP_E_COBS = 2,     /* not valid COBS (a block runs past the frame end) */
    MP_E_SHORT = 3,    /* shorter than type + seq + CRC */
    MP_E_CRC = 4,      /* CRC mismatch */
    MP_E_TYPE = 5,     /* CRC fine, unknown message type */
    MP_E_LENGTH = 6    /* CRC fine, body length wrong for the type */
};

typedef struct {
    uint8_t version;
} mp_hello;

typedef struct {
    uint8_t version;
    uint8_t fw_major, fw_minor, fw_patch;
    uint8_t joints;      /* joints driven; CONFIG and TARGET carry exactly this many */
    uint16_t period_us;  /* PWM period */
    uint16_t min_us;     /* absolute pulse bounds the firmware accepts in CONFIG */
    uint16_t max_us;
    uint16_t watchdog_max_ms;
} mp_hello_reply;

typedef struct {
    uint8_t joints;       /* 1..MP_MAX_JOINTS */
    uint16_t watchdog_ms; /* hold after this long without a TARGET */
    uint16_t max_step_us; /* per PWM period; 0 = no speed limit */
    uint16_t min_us[MP_MAX_JOINTS];
    uint16_t max_us[MP_MAX_JOINTS];
} mp_config;

typedef struct {
    uint8_t joints;
    uint16_t us[MP_MAX_JOINTS];
} mp_pulses;

typedef struct {
    uint8_t reply_to; /* type answered, 0 = unsolicited (watchdog report) */
    uint8_t result;   /* enum mp_result */
    uint8_t flags;    /* MP_F_* */
    uint16_t last_seq; /* seq of the last accepted frame */
    uint16_t bad_frames;
    uint16_t rejected;
    uint16_t clamped;
    uint16_t seq_gaps;
    uint16_t watchdog_trips;
    uint32_t time_us; /* device clock, wraps */
    mp_pulses out;    /* pulses currently output */
} mp_status;

typedef struct {
    uint8_t type; /* enum mp_type */
    uint16_t seq;
    union {
        mp_hello hello;
        mp_hello_reply hello_reply;
        mp_config config;
        mp_pulses target;
        mp_status status;
    } u;
} mp_msg;

/* CRC-32 (IEEE 802.3 / zlib: reflected 0xEDB88320, init and xorout ~0). */
uint32_t mp_crc32(const uint8_t *data, size_t n);

/* COBS-encodes n bytes into dst (no delimiter). Returns the encoded length,
 * or 0 if cap is too small. */
size_t mp_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap);

/* Strictly decodes one COBS frame (delimiter not included; src must not
 * contain 0x00). Returns the decoded length, or -1 if the input is not valid
 * COBS or does not fit in cap. */
int mp_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst, size_t cap);

/* Serialises msg into payload bytes (type, seq, body); returns the length,
 * or 0 if the message is invalid (e.g. joints out of range). */
size_t mp_payload(const mp_msg *msg, uint8_t *out, size_t cap);

/* Parses payload bytes (CRC already checked and removed). */
enum mp_error mp_parse(const uint8_t *payload, size_t n, mp_msg *msg);

/* Encodes msg as COBS(payload || crc) followed by the 0x00 delimiter.
 * Returns the number of bytes written, or 0 on error. Senders put an extra
 * 0x00 before each frame so that noise before it ends as its own frame. */
size_t mp_encode(const mp_msg *msg, uint8_t *out, size_t cap);

/* Streaming decoder: feed it every received byte. */
typedef struct {
    uint8_t buf[MP_MAX_ENCODED];
    uint8_t len;
    uint8_t overflow; /* current frame exceeded buf: discard until 0x00 */
    uint8_t poisoned; /* bytes of the current frame were lost: reject it */
} mp_decoder;

enum mp_push {
    MP_PUSH_NONE = 0,  /* byte consumed, no frame finished */
    MP_PUSH_FRAME = 1, /* a valid frame finished; *msg holds it */
    MP_PUSH_BAD = 2    /* a corrupted frame finished; *err says why */
};

void mp_decoder_init(mp_decoder *d);
/* Marks the frame being received as damaged (e.g. UART overrun). */
void mp_decoder_poison(mp_decoder *d);
enum mp_push mp_decoder_push(mp_decoder *d, uint8_t byte, mp_msg *msg,
                             enum mp_error *err);

#ifdef __cplusplus
}
#endif

#endif /* MIMIC_PROTOCOL_H */
