/*
 * test_vectors.c - drives accel_rt_proto.h from a line-based script on stdin and prints
 * one result line per command; tests/test_protocol_c.py generates the script from
 * vectors.json and compares every output with the golden bytes and fields.
 *
 *   crc HEX                                      -> crc16 crc32c crc8 (hex)
 *   s_info MAJ MIN FMT FLAGS SERIAL DT LSB NEXT SENSOR  -> frame hex
 *   s_samples SENSOR FIRST STATUS TVALID TIME N A...     -> frame hex
 *   c_sample COUNTER INDEX STATUS ANGLE          -> payload hex
 *   c_samples_fd COUNTER INDEX STATUS N A...     -> payload hex ("ERR 0" if N = 0)
 *   c_info COUNTER MAJ MIN FMT FLAGS SERIAL DT LSB NEXT SENSOR -> 3 payloads hex (or ERR)
 *   s_output HEX | c_output HEX HEX HEX  -> SEQ INDEX ACCEL SIGMA_BITS AMPL_BITS FLAGS SENSOR
 *   s_health HEX | c_health HEX HEX [HEX]        -> STATE, 7 counters, windows_mismatch
 *                                                  ("-" when the frame has none), SENSOR
 *   c_health2 HEX HEX                            -> the same by the two-part (1.0) call
 *   s_request HEX | c_request HEX                -> COMMAND SENSOR
 *   s_vector HEX | c_vector HEX x8               -> VECTOR LINE (below) (1.2)
 *   s_vector_enc VECTOR LINE                     -> frame hex
 *   c_vector_enc COUNTER VECTOR LINE             -> 8 payloads hex
 *     VECTOR LINE = SEQ INDEX AX AY AZ SX_BITS SY_BITS SZ_BITS RXY RYZ RZX FLAGS ISO
 *                   PARITY_BITS MASK REF   (ISO "-" when ART_VEC_ISOLATED is clear)
 * Decode failures print "ERR code". Build: cc -std=c99 -Wall -Wextra -pedantic -O2
 */
#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "accel_rt_proto.h"

static uint8_t frame[ART_MAX_FRAME_LEN];
static uint8_t parts[3][64];
static uint8_t vparts[ART_CAN_VECTOR_PARTS][8];
static int32_t angles[ART_MAX_SERIAL_SAMPLES];

static char *next_tok(void) { return strtok(NULL, " \t\r\n"); }
static long long num(void) {
    char *t = next_tok();
    return t ? strtoll(t, NULL, 0) : 0;
}
static size_t unhex(const char *s, uint8_t *out, size_t cap) {
    size_t n = 0;
    while (s && s[0] && s[1] && n < cap) {
        unsigned v;
        sscanf(s, "%2x", &v);
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}
static void put_hex(const uint8_t *p, size_t n) {
    for (size_t i = 0; i < n; i++) printf("%02x", p[i]);
}
static uint32_t f32_bits(float f) {
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    return u;
}
static void print_output(int r, const art_output_t *o) {
    if (r != ART_OK) {
        printf("ERR %d\n", r);
        return;
    }
    printf("%" PRIu32 " %" PRIu32 " %" PRId64 " %08" PRIx32 " %08" PRIx32 " %u %u\n",
           o->sequence, o->sample_index, o->acceleration_nms2, f32_bits(o->sigma),
           f32_bits(o->amplitude), (unsigned)o->flags, (unsigned)o->sensor);
}
static void print_health(int r, const art_health_t *h) {
    if (r != ART_OK) {
        printf("ERR %d\n", r);
        return;
    }
    printf("%u %" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRIu32 " %" PRIu32,
           (unsigned)h->state, h->frames_ok, h->crc_failures, h->resyncs, h->gaps,
           h->samples_lost, h->duplicates, h->resets);
    if (h->has_windows_mismatch) printf(" %" PRIu32, h->windows_mismatch);
    else printf(" -");
    printf(" %u\n", (unsigned)h->sensor);
}
static float f32_of(uint32_t u) {
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}
static void print_vector(int r, const art_vector_t *v) {
    if (r != ART_OK) {
        printf("ERR %d\n", r);
        return;
    }
    printf("%" PRIu32 " %" PRIu32, v->sequence, v->sample_index);
    for (int k = 0; k < 3; k++) printf(" %" PRId64, v->acceleration_nms2[k]);
    for (int k = 0; k < 3; k++) printf(" %08" PRIx32, f32_bits(v->sigma[k]));
    for (int k = 0; k < 3; k++) printf(" %d", (int)v->correlation[k]);
    printf(" %u", (unsigned)v->flags);
    if (v->flags & ART_VEC_ISOLATED) printf(" %u", (unsigned)v->isolated_sensor);
    else printf(" -");
    printf(" %08" PRIx32 " %u %u\n", f32_bits(v->parity_norm), (unsigned)v->sensor_mask,
           (unsigned)v->reference_sensor);
}
static uint32_t hexnum(void) { /* float bit patterns are printed as bare hex */
    char *t = next_tok();
    return t ? (uint32_t)strtoul(t, NULL, 16) : 0u;
}
static void read_vector(art_vector_t *v) {
    v->sequence = (uint32_t)num();
    v->sample_index = (uint32_t)num();
    for (int k = 0; k < 3; k++) v->acceleration_nms2[k] = (int64_t)num();
    for (int k = 0; k < 3; k++) v->sigma[k] = f32_of(hexnum());
    for (int k = 0; k < 3; k++) v->correlation[k] = (int16_t)num();
    v->flags = (uint8_t)num();
    char *iso = next_tok();
    v->isolated_sensor = (iso && iso[0] != '-') ? (uint8_t)strtol(iso, NULL, 0) : 0u;
    v->parity_norm = f32_of(hexnum());
    v->sensor_mask = (uint16_t)num();
    v->reference_sensor = (uint8_t)num();
}
static void read_info(art_device_info_t *info) {
    info->protocol_major = (uint8_t)num();
    info->protocol_minor = (uint8_t)num();
    info->sample_format = (uint8_t)num();
    info->flags = (uint8_t)num();
    info->device_serial = (uint32_t)num();
    info->sample_interval_ns = (uint32_t)num();
    info->angle_lsb_frad = (uint32_t)num();
    info->next_sample_index = (uint32_t)num();
    info->sensor = (uint8_t)num();
}

int main(void) {
    static char line[16384];
    while (fgets(line, sizeof line, stdin)) {
        char *cmd = strtok(line, " \t\r\n");
        if (!cmd) continue;
        if (!strcmp(cmd, "crc")) {
            size_t n = unhex(next_tok(), frame, sizeof frame);
            printf("%04x %08" PRIx32 " %02x\n", art_crc16_ccitt_false(frame, n),
                   art_crc32c(frame, n), art_crc8_autosar(frame, n));
        } else if (!strcmp(cmd, "s_info")) {
            art_device_info_t info;
            read_info(&info);
            size_t n = art_serial_encode_device_info(frame, sizeof frame, &info);
            put_hex(frame, n);
            printf("\n");
        } else if (!strcmp(cmd, "s_samples")) {
            uint8_t sensor = (uint8_t)num();
            uint32_t first = (uint32_t)num();
            uint8_t status = (uint8_t)num();
            int tvalid = (int)num();
            uint32_t time_us = (uint32_t)num();
            uint16_t n = (uint16_t)num();
            for (uint16_t k = 0; k < n && k < ART_MAX_SERIAL_SAMPLES; k++)
                angles[k] = (int32_t)num();
            size_t len = art_serial_encode_samples_sensor(frame, sizeof frame, sensor, first,
                                                          status, tvalid, time_us, angles, n);
            put_hex(frame, len);
            printf("\n");
        } else if (!strcmp(cmd, "c_sample")) {
            uint8_t counter = (uint8_t)num();
            uint16_t index = (uint16_t)num();
            uint8_t status = (uint8_t)num();
            int32_t angle = (int32_t)num();
            art_can_encode_sample(parts[0], counter, index, status, angle);
            put_hex(parts[0], 8);
            printf("\n");
        } else if (!strcmp(cmd, "c_samples_fd")) {
            uint8_t counter = (uint8_t)num();
            uint16_t index = (uint16_t)num();
            uint8_t status = (uint8_t)num();
            uint8_t n = (uint8_t)num();
            for (uint8_t k = 0; k < n && k < ART_CAN_FD_SAMPLES; k++) angles[k] = (int32_t)num();
            if (!art_can_encode_samples_fd(parts[0], counter, index, status, angles, n)) {
                printf("ERR 0\n"); /* n == 0: nothing to send */
                continue;
            }
            put_hex(parts[0], 64);
            printf("\n");
        } else if (!strcmp(cmd, "c_info")) {
            uint8_t counter = (uint8_t)num();
            art_device_info_t info;
            read_info(&info);
            int r = art_can_encode_device_info(parts[0], parts[1], parts[2], counter, &info);
            if (r != ART_OK) {
                printf("ERR %d\n", r);
                continue;
            }
            for (int k = 0; k < 3; k++) {
                put_hex(parts[k], 8);
                printf(k < 2 ? " " : "\n");
            }
        } else if (!strcmp(cmd, "s_output")) {
            art_output_t o;
            size_t n = unhex(next_tok(), frame, sizeof frame);
            print_output(art_serial_decode_output(frame, n, &o), &o);
        } else if (!strcmp(cmd, "c_output")) {
            art_output_t o;
            for (int k = 0; k < 3; k++) unhex(next_tok(), parts[k], 8);
            print_output(art_can_decode_output(parts[0], parts[1], parts[2], &o), &o);
        } else if (!strcmp(cmd, "s_health")) {
            art_health_t h;
            size_t n = unhex(next_tok(), frame, sizeof frame);
            print_health(art_serial_decode_health(frame, n, &h), &h);
        } else if (!strcmp(cmd, "c_health")) {
            art_health_t h;
            for (int k = 0; k < 2; k++) unhex(next_tok(), parts[k], 8);
            const char *model = next_tok(); /* the optional ART_HealthModel part */
            if (model) unhex(model, parts[2], 8);
            print_health(art_can_decode_health_model(parts[0], parts[1], model ? parts[2] : NULL,
                                                     &h), &h);
        } else if (!strcmp(cmd, "c_health2")) {
            art_health_t h;
            for (int k = 0; k < 2; k++) unhex(next_tok(), parts[k], 8);
            print_health(art_can_decode_health(parts[0], parts[1], &h), &h);
        } else if (!strcmp(cmd, "s_request") || !strcmp(cmd, "c_request")) {
            uint8_t command = 0;
            size_t n = unhex(next_tok(), frame, sizeof frame);
            int r = cmd[0] == 's' ? art_serial_decode_request(frame, n, &command)
                                  : art_can_decode_request(frame, &command);
            unsigned sensor = cmd[0] == 's' ? art_serial_frame_sensor(frame) : 0u;
            if (r != ART_OK) printf("ERR %d\n", r);
            else printf("%u %u\n", (unsigned)command, sensor);
        } else if (!strcmp(cmd, "s_vector")) {
            art_vector_t v;
            size_t n = unhex(next_tok(), frame, sizeof frame);
            print_vector(art_serial_decode_vector(frame, n, &v), &v);
        } else if (!strcmp(cmd, "c_vector")) {
            art_vector_t v;
            for (unsigned k = 0; k < ART_CAN_VECTOR_PARTS; k++) unhex(next_tok(), vparts[k], 8);
            print_vector(art_can_decode_vector((const uint8_t(*)[8])vparts, &v), &v);
        } else if (!strcmp(cmd, "s_vector_enc")) {
            art_vector_t v;
            read_vector(&v);
            put_hex(frame, art_serial_encode_vector(frame, sizeof frame, &v));
            printf("\n");
        } else if (!strcmp(cmd, "c_vector_enc")) {
            art_vector_t v;
            uint8_t counter = (uint8_t)num();
            read_vector(&v);
            art_can_encode_vector(vparts, counter, &v);
            for (unsigned k = 0; k < ART_CAN_VECTOR_PARTS; k++) {
                put_hex(vparts[k], 8);
                printf(k + 1 < ART_CAN_VECTOR_PARTS ? " " : "\n");
            }
        } else {
            printf("ERR unknown-command %s\n", cmd);
        }
    }
    return 0;
}
