/*
 * Host unit test of src/protocol.c (the exact file linked into the firmware) against the
 * golden vectors in hardware/protocol_vectors.json, shared with tests/test_rig_protocol.py.
 *
 * The JSON reader is deliberately tiny: it walks the innermost {...} objects (the vector
 * file has flat objects only) and reads "key": "hex" / "key": number fields.
 * Exit status 0 when every vector passes; prints one line per failure.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "protocol.h"

static int failures, checks;

#define CHECK(cond, ...)                                                                     \
    do {                                                                                     \
        checks++;                                                                            \
        if (!(cond)) {                                                                       \
            failures++;                                                                      \
            printf("FAIL: ");                                                                \
            printf(__VA_ARGS__);                                                             \
            printf("\n");                                                                    \
        }                                                                                    \
    } while (0)

/* Find "key": inside [obj, end); return pointer after the colon and spaces, or NULL. */
static const char *find_key(const char *obj, const char *end, const char *key)
{
    char pat[64];
    snprintf(pat, sizeof pat, "\"%s\"", key);
    size_t n = strlen(pat);
    for (const char *p = obj; p + n < end; p++) {
        if (strncmp(p, pat, n) == 0) {
            const char *q = p + n;
            while (q < end && *q == ' ')
                q++;
            if (q >= end || *q != ':')
                continue; /* a string value equal to the key, not the key */
            q++;
            while (q < end && *q == ' ')
                q++;
            return q;
        }
    }
    return NULL;
}

/* Read a "hex" string value into out; returns the byte count or -1. */
static int get_hex(const char *obj, const char *end, const char *key, uint8_t *out, int cap)
{
    const char *p = find_key(obj, end, key);
    if (!p || *p != '"')
        return -1;
    p++;
    int n = 0;
    while (p < end && *p != '"') {
        unsigned v;
        if (n >= cap || sscanf(p, "%2x", &v) != 1)
            return -1;
        out[n++] = (uint8_t)v;
        p += 2;
    }
    return n;
}

static int get_str(const char *obj, const char *end, const char *key, char *out, int cap)
{
    const char *p = find_key(obj, end, key);
    if (!p || *p != '"')
        return -1;
    p++;
    int n = 0;
    while (p < end && *p != '"' && n < cap - 1)
        out[n++] = *p++;
    out[n] = 0;
    return n;
}

static long get_num(const char *obj, const char *end, const char *key, int *ok)
{
    const char *p = find_key(obj, end, key);
    *ok = p && p < end && (*p == '-' || (*p >= '0' && *p <= '9'));
    return *ok ? strtol(p, NULL, 10) : 0;
}

static const char *err_name(int e)
{
    switch (e) {
    case PROTO_ERR_EMPTY: return "empty";
    case PROTO_ERR_COBS: return "cobs";
    case PROTO_ERR_SHORT: return "short";
    case PROTO_ERR_CRC: return "crc";
    case PROTO_ERR_TOO_LONG: return "too_long";
    default: return "ok";
    }
}

static void test_object(const char *o, const char *e)
{
    uint8_t a[600], b[600], c[600];
    char name[64] = "?";
    int ok;
    get_str(o, e, "name", name, sizeof name);

    if (find_key(o, e, "crc")) { /* CRC vector */
        int n = get_hex(o, e, "data_hex", a, sizeof a);
        long want = get_num(o, e, "crc", &ok);
        CHECK(n >= 0 && ok && ufsmm_crc16(a, (size_t)n) == (uint16_t)want,
              "crc16 of %d bytes: got 0x%04X want 0x%04lX", n, ufsmm_crc16(a, (size_t)(n < 0 ? 0 : n)), want);
        return;
    }
    if (find_key(o, e, "decoded_hex")) { /* COBS vector */
        int nd = get_hex(o, e, "decoded_hex", a, sizeof a);
        int ne = get_hex(o, e, "encoded_hex", b, sizeof b);
        size_t m = ufsmm_cobs_encode(a, (size_t)nd, c);
        CHECK((int)m == ne && memcmp(b, c, m) == 0, "cobs_encode of %d bytes", nd);
        int d = ufsmm_cobs_decode(b, (size_t)ne, c, sizeof c);
        CHECK(d == nd && memcmp(a, c, (size_t)nd) == 0, "cobs_decode of %d bytes: got %d", ne, d);
        return;
    }
    int nf = get_hex(o, e, "frame_hex", a, sizeof a);
    if (nf < 1)
        return; /* not a vector object */
    char want_err[32];
    if (get_str(o, e, "error", want_err, sizeof want_err) > 0) { /* invalid frame */
        uint8_t t, s, pl[UFSMM_MAX_PAYLOAD];
        size_t plen;
        int r = ufsmm_frame_parse(a, (size_t)nf - 1, &t, &s, pl, &plen);
        CHECK(strcmp(err_name(r), want_err) == 0, "%s: parse gave %s, want %s", name,
              err_name(r), want_err);
        return;
    }
    long type = get_num(o, e, "type", &ok);
    long seq = get_num(o, e, "seq", &ok);
    int np = get_hex(o, e, "payload_hex", b, sizeof b);
    size_t m = ufsmm_frame_build((uint8_t)type, (uint8_t)seq, b, (size_t)np, c);
    CHECK((int)m == nf && memcmp(a, c, m) == 0, "%s: frame_build differs", name);
    uint8_t t, s, pl[UFSMM_MAX_PAYLOAD];
    size_t plen = 0;
    int r = ufsmm_frame_parse(a, (size_t)nf - 1, &t, &s, pl, &plen);
    CHECK(r == PROTO_OK && t == type && s == seq && (int)plen == np && memcmp(pl, b, plen) == 0,
          "%s: frame_parse gave %s", name, err_name(r));
    /* Every single-bit corruption of the body must be rejected (CRC16 catches all 1-bit errors). */
    for (int i = 0; i < nf - 1; i++) {
        for (int bit = 0; bit < 8; bit++) {
            memcpy(c, a, (size_t)nf);
            c[i] ^= (uint8_t)(1 << bit);
            if (c[i] == 0)
                continue; /* would split the frame: a different test */
            r = ufsmm_frame_parse(c, (size_t)nf - 1, &t, &s, pl, &plen);
            CHECK(r != PROTO_OK, "%s: bit %d of byte %d flipped was accepted", name, bit, i);
        }
    }
}

int main(int argc, char **argv)
{
    const char *path = argc > 1 ? argv[1] : "../protocol_vectors.json";
    FILE *f = fopen(path, "rb");
    if (!f) {
        perror(path);
        return 2;
    }
    static char buf[1 << 20];
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    fclose(f);
    buf[n] = 0;
    int objects = 0;
    const char *p = buf + 1; /* skip the document's own '{' */
    for (;;) {
        const char *o = strchr(p, '{');
        if (!o)
            break;
        const char *e = strchr(o, '}');
        if (!e)
            break;
        test_object(o, e);
        objects++;
        p = e + 1;
    }
    printf("protocol vectors: %d objects, %d checks, %d failures\n", objects, checks, failures);
    return failures == 0 && objects > 0 ? 0 : 1;
}
