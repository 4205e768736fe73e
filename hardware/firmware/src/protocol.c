/* ufsmm wire protocol: CRC16-CCITT, COBS, frame build/parse. See protocol.h. */
#include "protocol.h"

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.
 * Bitwise rather than table-driven: 36-byte frames at 115200 baud leave the AVR ample time,
 * and it keeps 512 bytes of table out of flash/RAM. */
uint16_t ufsmm_crc16(const uint8_t *data, size_t len)
{
    uint16_t crc = 0xFFFF;
    for (size_t i = 0; i < len; i++) {
        crc ^= (uint16_t)data[i] << 8;
        for (uint8_t b = 0; b < 8; b++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

size_t ufsmm_cobs_encode(const uint8_t *in, size_t len, uint8_t *out)
{
    size_t code_idx = 0, o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < len; i++) {
        if (in[i] == 0) {
            out[code_idx] = code;
            code_idx = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF && i + 1 < len) {
                out[code_idx] = code;
                code_idx = o++;
                code = 1;
            }
        }
    }
    out[code_idx] = code;
    return o;
}

int ufsmm_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap)
{
    size_t i = 0, o = 0;
    while (i < len) {
        uint8_t code = in[i++];
        if (code == 0)
            return -1;
        for (uint8_t k = 1; k < code; k++) {
            if (i >= len || in[i] == 0 || o >= out_cap)
                return -1;
            out[o++] = in[i++];
        }
        if (code != 0xFF && i < len) {
            if (o >= out_cap)
                return -1;
            out[o++] = 0;
        }
    }
    return (int)o;
}

size_t ufsmm_frame_build(uint8_t type, uint8_t seq, const uint8_t *payload, size_t payload_len,
                         uint8_t *out)
{
    uint8_t raw[UFSMM_MAX_RAW];
    if (payload_len > UFSMM_MAX_PAYLOAD)
        return 0;
    raw[0] = type;
    raw[1] = seq;
    for (size_t i = 0; i < payload_len; i++)
        raw[2 + i] = payload[i];
    uint16_t crc = ufsmm_crc16(raw, 2 + payload_len);
    put_u16(&raw[2 + payload_len], crc);
    size_t n = ufsmm_cobs_encode(raw, 4 + payload_len, out);
    out[n++] = 0x00;
    return n;
}

int ufsmm_frame_parse(const uint8_t *enc, size_t enc_len, uint8_t *type, uint8_t *seq,
                      uint8_t *payload, size_t *payload_len)
{
    uint8_t raw[UFSMM_MAX_RAW];
    if (enc_len == 0)
        return PROTO_ERR_EMPTY;
    if (enc_len > UFSMM_MAX_BODY)
        return PROTO_ERR_TOO_LONG;
    int n = ufsmm_cobs_decode(enc, enc_len, raw, sizeof raw);
    if (n < 0)
        return PROTO_ERR_COBS;
    if (n < 4)
        return PROTO_ERR_SHORT;
    if (ufsmm_crc16(raw, (size_t)n - 2) != get_u16(&raw[n - 2]))
        return PROTO_ERR_CRC;
    *type = raw[0];
    *seq = raw[1];
    *payload_len = (size_t)n - 4;
    for (size_t i = 0; i < *payload_len; i++)
        payload[i] = raw[2 + i];
    return PROTO_OK;
}
