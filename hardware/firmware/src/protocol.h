/*
 * ufsmm coil-driver wire protocol: framing and message layouts.
 *
 * Shared, unchanged, by the AVR firmware and the host C unit test
 * (hardware/firmware/test/test_protocol.c). Plain C99, no AVR headers, no malloc.
 * See hardware/PROTOCOL.md for the specification this implements.
 */
#ifndef UFSMM_PROTOCOL_H
#define UFSMM_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#define UFSMM_PROTOCOL_VERSION 1

/* Raw frame: type(1) seq(1) payload(0..UFSMM_MAX_PAYLOAD) crc16(2, little-endian). */
#define UFSMM_MAX_PAYLOAD 32
#define UFSMM_MAX_RAW (2 + UFSMM_MAX_PAYLOAD + 2)
/* COBS adds exactly one byte to a block of fewer than 255 bytes: the longest encoded frame is
 * 37 bytes (UFSMM_MAX_BODY), 38 on the wire with its 0x00 delimiter (UFSMM_MAX_ENCODED). A
 * receiver buffers at most UFSMM_MAX_BODY bytes; one more before a delimiter is a bad frame. */
#define UFSMM_MAX_BODY (UFSMM_MAX_RAW + 1)
#define UFSMM_MAX_ENCODED (UFSMM_MAX_BODY + 1)

/* Message types. Host -> board: 0x01..0x7F; board -> host: 0x80..0xFF. */
enum {
    MSG_HELLO_REQ = 0x01,
    MSG_ARM = 0x02,
    MSG_DISARM = 0x03,
    MSG_SET_CURRENTS = 0x04,
    MSG_GET_STATUS = 0x05,
    MSG_CLEAR_FAULT = 0x06,
    MSG_HELLO = 0x81,
    MSG_ACK = 0x82,
    MSG_STATUS = 0x85
};

/* ACK codes. */
enum {
    ACK_OK = 0,
    ACK_CLAMPED = 1,       /* accepted, but clamped to the board's limits */
    ACK_NOT_ARMED = 2,     /* SET_CURRENTS while disarmed: ignored */
    ACK_FAULT_LATCHED = 3, /* refused: a latched fault needs CLEAR_FAULT first */
    ACK_BAD_LENGTH = 4,    /* payload length wrong for this type */
    ACK_UNKNOWN_TYPE = 5
};

/* Fault / flag bits (STATUS.faults). The low byte latches and disarms. */
#define FAULT_WATCHDOG (1u << 0)  /* no valid SET_CURRENTS for watchdog_ms while armed */
#define FAULT_RESET (1u << 1)     /* the board (re)started: any reset cause */
#define FAULT_HW_WDT (1u << 2)    /* that reset was the hardware watchdog (a hang) */
#define FAULT_BROWNOUT (1u << 3)  /* that reset was a brown-out */
#define FAULT_I2T (1u << 4)       /* a coil's I^2t estimate exceeded its rating */
#define FLAG_CLAMPED (1u << 8)    /* a request was clamped since the last CLEAR_FAULT */
#define FLAG_BAD_FRAME (1u << 9)  /* a bad frame was received since the last CLEAR_FAULT */
#define FAULT_LATCH_MASK 0x00FFu

/* Decode errors. */
enum {
    PROTO_OK = 0,
    PROTO_ERR_EMPTY = -1,
    PROTO_ERR_COBS = -2,
    PROTO_ERR_SHORT = -3,
    PROTO_ERR_CRC = -4,
    PROTO_ERR_TOO_LONG = -5
};

/* Payload sizes. */
#define HELLO_PAYLOAD_LEN 18
#define SET_CURRENTS_PAYLOAD_LEN 8
#define ACK_PAYLOAD_LEN 6
#define STATUS_PAYLOAD_LEN 27

uint16_t ufsmm_crc16(const uint8_t *data, size_t len);

/* COBS-encode len bytes into out (no delimiter). Returns the encoded length. */
size_t ufsmm_cobs_encode(const uint8_t *in, size_t len, uint8_t *out);

/* COBS-decode (no delimiter in input). Returns decoded length, or -1 if malformed or
 * longer than out_cap. */
int ufsmm_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap);

/* Build a complete wire frame (COBS + trailing 0x00) into out, which must hold
 * UFSMM_MAX_ENCODED bytes. Returns its length, or 0 if payload_len > UFSMM_MAX_PAYLOAD. */
size_t ufsmm_frame_build(uint8_t type, uint8_t seq, const uint8_t *payload, size_t payload_len,
                         uint8_t *out);

/* Parse one frame given WITHOUT its 0x00 delimiter. On success fills type, seq, payload
 * (capacity UFSMM_MAX_PAYLOAD) and *payload_len and returns PROTO_OK; else a PROTO_ERR_*
 * (checked in this order: EMPTY, TOO_LONG (enc_len > UFSMM_MAX_BODY), COBS, SHORT, CRC). */
int ufsmm_frame_parse(const uint8_t *enc, size_t enc_len, uint8_t *type, uint8_t *seq,
                      uint8_t *payload, size_t *payload_len);

/* Little-endian helpers. */
static inline void put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}
static inline uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static inline int16_t get_i16(const uint8_t *p) { return (int16_t)get_u16(p); }

#endif
