/*
 * accel_rt_proto.h - accel-rt wire protocol 1.2, C99 reference (header-only, no malloc).
 *
 * The sensor side: encode device-info and sample frames for the serial link and for
 * CAN / CAN FD, decode the host's output, health and request frames, and the three CRCs.
 * Since 1.2: a sensor id on serial frames (several sensors on one link; the `sensor` member,
 * 0 = the single-sensor default and the 1.1 bytes), and the host's Vector frame (encode and
 * decode, serial and the CAN Vector block).
 * Every multi-byte field is little-endian; floats are IEEE-754 binary32.
 * The specification is firmware_protocol/SPEC.md; the golden vectors in
 * firmware_protocol/vectors.json are reproduced byte for byte by test_vectors.c.
 *
 * Usage: #include "accel_rt_proto.h" in any number of files (all functions are static).
 */
#ifndef ACCEL_RT_PROTO_H
#define ACCEL_RT_PROTO_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define ART_PROTOCOL_MAJOR 1u
#define ART_PROTOCOL_MINOR 2u /* 1.2: sensor ids, Vector frame; 1.1: MODEL_MISMATCH, ... */

/* ---- serial framing ------------------------------------------------------------- */
#define ART_SYNC0 0xA5u
#define ART_SYNC1 0x5Au
#define ART_HEADER_LEN 8u
#define ART_CRC_LEN 4u
#define ART_MAX_SERIAL_SAMPLES 256u
#define ART_SAMPLES_HEADER_LEN 12u
#define ART_MAX_PAYLOAD_LEN (ART_SAMPLES_HEADER_LEN + 4u * ART_MAX_SERIAL_SAMPLES) /* 1036 */
#define ART_MAX_FRAME_LEN (ART_HEADER_LEN + ART_MAX_PAYLOAD_LEN + ART_CRC_LEN)     /* 1048 */

enum art_frame_type {
    ART_FRAME_DEVICE_INFO = 0x01,
    ART_FRAME_SAMPLES = 0x02,
    ART_FRAME_OUTPUT = 0x03,
    ART_FRAME_HEALTH = 0x04,
    ART_FRAME_REQUEST = 0x05,
    ART_FRAME_VECTOR = 0x06 /* since 1.2, host -> bus */
};
/* since 1.2: type | ART_FRAME_SENSOR_BIT (0x41-0x45) = that frame of the sensor whose id is
 * header byte 3; sensor 0 is sent with the plain type and byte 3 = 0 (the 1.1 bytes). */
#define ART_FRAME_SENSOR_BIT 0x40u

#define ART_DEVICE_INFO_LEN 20u
#define ART_OUTPUT_LEN 28u
#define ART_HEALTH_LEN 32u          /* minimum (1.0 layout) */
#define ART_HEALTH_MISMATCH_LEN 36u /* since 1.1: uint32 windows_mismatch at offset 32 */
#define ART_REQUEST_LEN 4u
#define ART_VECTOR_LEN 60u /* since 1.2 */

/* sample status bits (per frame; start a new frame when the status changes) */
#define ART_STATUS_VALID 0x01u
#define ART_STATUS_SATURATED 0x02u
#define ART_STATUS_SENSOR_FAULT 0x04u
#define ART_STATUS_TIME_VALID 0x08u /* serial only: device_time_us is meaningful */

#define ART_INFO_BOOT 0x01u  /* first device info since reset */
#define ART_INFO_REPLY 0x02u /* answer to a request */

#define ART_OUT_WARMING_UP 0x01u
#define ART_OUT_TRACKING 0x02u
#define ART_OUT_GAP_DEGRADED 0x04u
#define ART_OUT_FAULT 0x08u
/* since 1.1: the window's chi-square is beyond the configured tail probability: the model
 * (noise R, basis) does not explain the data and sigma is not trustworthy */
#define ART_OUT_MODEL_MISMATCH 0x10u
#define ART_OUT_FLAGS_MASK 0x1Fu /* bits 5-7 reserved */

/* Vector flags (since 1.2) */
#define ART_VEC_DEGRADED 0x01u       /* a contributing estimate GAP_DEGRADED, or a sensor left out */
#define ART_VEC_FAULT 0x02u          /* do not use the vector */
#define ART_VEC_MODEL_MISMATCH 0x04u /* covariance not trustworthy */
#define ART_VEC_PARITY_FAULT 0x08u   /* parity residual beyond the configured threshold */
#define ART_VEC_ISOLATED 0x10u       /* isolated_sensor names the inconsistent sensor */
#define ART_VEC_FLAGS_MASK 0x1Fu
#define ART_VEC_MAX_SENSORS 16u      /* sensor_mask: bit k = sensor k */
#define ART_CORRELATION_SCALE 32767  /* correlation counts: +-32767 = +-1; -32768 invalid */

#define ART_SAMPLE_FORMAT_I32 1u
#define ART_DEFAULT_ANGLE_LSB_FRAD 1000000u /* 1 nrad per count */
#define ART_REQUEST_SEND_DEVICE_INFO 1u

/* ---- CAN ----------------------------------------------------------------------------- */
#define ART_CAN_DEFAULT_BASE_ID 0x100u
enum art_can_offset {
    ART_CAN_SAMPLES = 0x00,        /* 8 bytes, 1 sample */
    ART_CAN_SAMPLES_FD = 0x01,     /* 64 bytes, up to 14 samples */
    ART_CAN_OUTPUT_ACCEL = 0x02,
    ART_CAN_OUTPUT_QUALITY = 0x03,
    ART_CAN_OUTPUT_SWING = 0x04,
    ART_CAN_INFO_IDENTITY = 0x05,
    ART_CAN_INFO_TIMING = 0x06,
    ART_CAN_INFO_SCALE = 0x07,
    ART_CAN_HEALTH_LINK = 0x08,
    ART_CAN_HEALTH_SAMPLES = 0x09,
    ART_CAN_REQUEST = 0x0A,
    ART_CAN_HEALTH_MODEL = 0x0B /* since 1.1: optional Health part, see ModelPart */
};
/* ART_HealthSamples byte 1 bit 4 (signal ModelPart, bit 12): ART_HealthModel with the same
 * counter completes this Health. ART_OutputQuality byte 1 bit 4 (bit 12): ModelMismatch. */
#define ART_CAN_MODEL_PART 0x10u
#define ART_CAN_FD_SAMPLES 14u
/* since 1.2: ART_InfoScale byte 6 (bits 48-55) = Sensor, the device's sensor id */

/* The Vector block (since 1.2): 8 classic messages at vector_base_id + offset, E2E DataID
 * = ART_CAN_VECTOR_DATA_ID + offset, all with one counter. */
#define ART_CAN_DEFAULT_VECTOR_BASE_ID 0x1F0u
#define ART_CAN_VECTOR_DATA_ID 0x20u
#define ART_CAN_VECTOR_PARTS 8u
enum art_can_vector_offset {
    ART_CAN_VECTOR_ACCEL_X = 0x00, /* flags Degraded..ParityFault (bits 12-15), int48 x */
    ART_CAN_VECTOR_ACCEL_Y = 0x01,
    ART_CAN_VECTOR_ACCEL_Z = 0x02,
    ART_CAN_VECTOR_SIGMA_X = 0x03, /* float32 sigma_x, int16 rho_xy */
    ART_CAN_VECTOR_SIGMA_Y = 0x04, /* float32 sigma_y, int16 rho_yz */
    ART_CAN_VECTOR_SIGMA_Z = 0x05, /* float32 sigma_z, int16 rho_zx */
    ART_CAN_VECTOR_PARITY = 0x06,  /* float32 parity norm, uint16 sequence */
    ART_CAN_VECTOR_STATUS = 0x07   /* Isolated (bit 12), index16, mask16, isolated, reference */
};

/* ---- results -------------------------------------------------------------------------- */
enum art_result {
    ART_OK = 0,
    ART_E_SHORT = -1,      /* fewer bytes than the frame needs */
    ART_E_SYNC = -2,       /* no sync bytes at the start */
    ART_E_HEADER_CRC = -3, /* CRC-16 of the serial header */
    ART_E_LENGTH = -4,     /* length field out of range for the type */
    ART_E_CRC = -5,        /* CRC-32C (serial) or E2E CRC-8 (CAN) */
    ART_E_TYPE = -6,       /* not the expected frame type */
    ART_E_COUNTER = -7,    /* CAN parts of one frame carry different counters */
    ART_E_RANGE = -8       /* a field does not fit its wire type (encoders) */
};

typedef struct {
    uint8_t protocol_major;
    uint8_t protocol_minor;
    uint8_t sample_format;
    uint8_t flags;
    uint32_t device_serial;
    uint32_t sample_interval_ns;
    uint32_t angle_lsb_frad;
    uint32_t next_sample_index;
    uint8_t sensor; /* since 1.2: 0 = single sensor (1.1 bytes) */
} art_device_info_t;

typedef struct {
    uint32_t sequence;     /* CAN: low 16 bits */
    uint32_t sample_index; /* CAN: low 16 bits */
    int64_t acceleration_nms2;
    float sigma;     /* m/s^2 */
    float amplitude; /* rad */
    uint8_t flags;
    uint8_t sensor; /* since 1.2 (serial); CAN: 0, the base id is the sensor */
} art_output_t;

typedef struct {
    uint8_t state;
    uint32_t frames_ok, crc_failures, resyncs, gaps, samples_lost, duplicates, resets;
    uint8_t has_windows_mismatch; /* 0: a 1.0 frame (no counter), windows_mismatch = 0 */
    uint32_t windows_mismatch;    /* since 1.1: estimates sent with MODEL_MISMATCH */
    uint8_t sensor;               /* since 1.2 (serial); CAN: 0, the base id is the sensor */
} art_health_t;

/* since 1.2: the least-squares acceleration vector of N >= 3 sensors (host -> bus) */
typedef struct {
    uint32_t sequence;          /* CAN: low 16 bits */
    uint32_t sample_index;      /* reference sensor's sample index; CAN: low 16 bits */
    int64_t acceleration_nms2[3]; /* x, y, z in 1e-9 m/s^2 (CAN: int48, saturated + FAULT) */
    float sigma[3];             /* 1-sigma of x, y, z, m/s^2 */
    int16_t correlation[3];     /* rho_xy, rho_yz, rho_zx in counts of 1/32767 */
    uint8_t flags;              /* ART_VEC_* */
    uint8_t isolated_sensor;    /* valid with ART_VEC_ISOLATED, else 0 */
    float parity_norm;          /* m/s^2; 0 with 3 sensors */
    uint16_t sensor_mask;       /* contributing sensors, bit k = sensor k */
    uint8_t reference_sensor;   /* the sensor whose sample index sample_index is */
} art_vector_t;

/* ---- little-endian helpers -------------------------------------------------------- */
static inline void art_put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static inline void art_put_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}
static inline void art_put_u64(uint8_t *p, uint64_t v) {
    art_put_u32(p, (uint32_t)v);
    art_put_u32(p + 4, (uint32_t)(v >> 32));
}
static inline uint16_t art_get_u16(const uint8_t *p) {
    return (uint16_t)(p[0] | (uint16_t)p[1] << 8);
}
static inline uint32_t art_get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}
static inline uint64_t art_get_u64(const uint8_t *p) {
    return (uint64_t)art_get_u32(p) | (uint64_t)art_get_u32(p + 4) << 32;
}
/* unsigned -> signed without implementation-defined conversions */
static inline int64_t art_i64(uint64_t u) {
    return (u >> 63) ? -(int64_t)(~u) - 1 : (int64_t)u;
}
static inline float art_get_f32(const uint8_t *p) {
    uint32_t u = art_get_u32(p);
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}
static inline void art_put_f32(uint8_t *p, float f) {
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    art_put_u32(p, u);
}
static inline int16_t art_i16(uint16_t u) {
    return (u >> 15) ? (int16_t)(-(int32_t)(uint16_t)~u - 1) : (int16_t)u;
}

/* ---- CRCs (bitwise: small code, no tables) --------------------------------------- */
/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0; check 0x29B1 */
static inline uint16_t art_crc16_ccitt_false(const uint8_t *p, size_t n) {
    uint16_t crc = 0xFFFFu;
    while (n--) {
        crc ^= (uint16_t)(*p++) << 8;
        for (int k = 0; k < 8; k++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}
/* CRC-32C: poly 0x1EDC6F41 (reflected 0x82F63B78), init/xorout 0xFFFFFFFF; check 0xE3069283 */
static inline uint32_t art_crc32c_update(uint32_t crc, const uint8_t *p, size_t n) {
    while (n--) {
        crc ^= *p++;
        for (int k = 0; k < 8; k++) crc = (crc & 1u) ? (crc >> 1) ^ 0x82F63B78u : crc >> 1;
    }
    return crc;
}
static inline uint32_t art_crc32c(const uint8_t *p, size_t n) {
    return art_crc32c_update(0xFFFFFFFFu, p, n) ^ 0xFFFFFFFFu;
}
/* CRC-8/AUTOSAR: poly 0x2F, init 0xFF, no reflection, xorout 0xFF; check 0xDF */
static inline uint8_t art_crc8_autosar_update(uint8_t crc, const uint8_t *p, size_t n) {
    while (n--) {
        crc ^= *p++;
        for (int k = 0; k < 8; k++)
            crc = (crc & 0x80u) ? (uint8_t)((crc << 1) ^ 0x2Fu) : (uint8_t)(crc << 1);
    }
    return crc;
}
static inline uint8_t art_crc8_autosar(const uint8_t *p, size_t n) {
    return art_crc8_autosar_update(0xFFu, p, n) ^ 0xFFu;
}
/* E2E CRC of a CAN payload: DataID (the id offset) then payload bytes 1..len-1 */
static inline uint8_t art_e2e_crc(uint8_t offset, const uint8_t *data, size_t len) {
    uint8_t crc = art_crc8_autosar_update(0xFFu, &offset, 1);
    return art_crc8_autosar_update(crc, data + 1, len - 1) ^ 0xFFu;
}

/* ---- serial encode ------------------------------------------------------------------- */
/* Writes header and trailing CRC around a payload already placed at out + 8; sensor != 0
 * (since 1.2) takes the type's sensor variant (type | 0x40) with the id in header byte 3. */
static inline size_t art_serial_finish_sensor(uint8_t *out, uint8_t type, uint16_t payload_len,
                                              uint8_t sensor) {
    out[0] = ART_SYNC0;
    out[1] = ART_SYNC1;
    out[2] = sensor ? (uint8_t)(type | ART_FRAME_SENSOR_BIT) : type;
    out[3] = sensor; /* 0: reserved, as in 1.1 */
    art_put_u16(out + 4, payload_len);
    art_put_u16(out + 6, art_crc16_ccitt_false(out, 6));
    size_t body = ART_HEADER_LEN + payload_len;
    art_put_u32(out + body, art_crc32c(out, body));
    return body + ART_CRC_LEN;
}
static inline size_t art_serial_finish(uint8_t *out, uint8_t type, uint16_t payload_len) {
    return art_serial_finish_sensor(out, type, payload_len, 0);
}

/* Returns the frame length, or 0 if cap is too small. */
static inline size_t art_serial_encode_device_info(uint8_t *out, size_t cap,
                                                   const art_device_info_t *info) {
    if (cap < ART_HEADER_LEN + ART_DEVICE_INFO_LEN + ART_CRC_LEN) return 0;
    uint8_t *p = out + ART_HEADER_LEN;
    p[0] = info->protocol_major;
    p[1] = info->protocol_minor;
    p[2] = info->sample_format;
    p[3] = info->flags;
    art_put_u32(p + 4, info->device_serial);
    art_put_u32(p + 8, info->sample_interval_ns);
    art_put_u32(p + 12, info->angle_lsb_frad);
    art_put_u32(p + 16, info->next_sample_index);
    return art_serial_finish_sensor(out, ART_FRAME_DEVICE_INFO, ART_DEVICE_INFO_LEN,
                                    info->sensor);
}

/* n = 1..ART_MAX_SERIAL_SAMPLES angles of sensor `sensor` (since 1.2; 0 = the 1.1 frame);
 * status = ART_STATUS_* bits (TIME_VALID is set from time_valid). Returns the frame length,
 * or 0 if n or cap is out of range. */
static inline size_t art_serial_encode_samples_sensor(uint8_t *out, size_t cap, uint8_t sensor,
                                                      uint32_t first_index, uint8_t status,
                                                      int time_valid, uint32_t time_us,
                                                      const int32_t *angles, uint16_t n) {
    if (n == 0 || n > ART_MAX_SERIAL_SAMPLES) return 0;
    uint16_t len = (uint16_t)(ART_SAMPLES_HEADER_LEN + 4u * n);
    if (cap < (size_t)ART_HEADER_LEN + len + ART_CRC_LEN) return 0;
    uint8_t *p = out + ART_HEADER_LEN;
    p[0] = ART_SAMPLE_FORMAT_I32;
    p[1] = (uint8_t)((status & 0x07u) | (time_valid ? ART_STATUS_TIME_VALID : 0u));
    art_put_u16(p + 2, n);
    art_put_u32(p + 4, first_index);
    art_put_u32(p + 8, time_valid ? time_us : 0u);
    for (uint16_t k = 0; k < n; k++) art_put_u32(p + 12 + 4u * k, (uint32_t)angles[k]);
    return art_serial_finish_sensor(out, ART_FRAME_SAMPLES, len, sensor);
}
/* The 1.1 call: sensor 0. */
static inline size_t art_serial_encode_samples(uint8_t *out, size_t cap, uint32_t first_index,
                                               uint8_t status, int time_valid, uint32_t time_us,
                                               const int32_t *angles, uint16_t n) {
    return art_serial_encode_samples_sensor(out, cap, 0, first_index, status, time_valid,
                                            time_us, angles, n);
}

/* since 1.2: a Vector frame (60-byte payload). Returns the frame length, or 0 if cap is too
 * small. isolated_sensor is sent as 0 unless ART_VEC_ISOLATED is set. */
static inline size_t art_serial_encode_vector(uint8_t *out, size_t cap, const art_vector_t *v) {
    if (cap < ART_HEADER_LEN + ART_VECTOR_LEN + ART_CRC_LEN) return 0;
    uint8_t *p = out + ART_HEADER_LEN;
    art_put_u32(p, v->sequence);
    art_put_u32(p + 4, v->sample_index);
    for (int k = 0; k < 3; k++) {
        art_put_u64(p + 8 + 8 * k, (uint64_t)v->acceleration_nms2[k]);
        art_put_f32(p + 32 + 4 * k, v->sigma[k]);
        art_put_u16(p + 44 + 2 * k, (uint16_t)v->correlation[k]);
    }
    p[50] = v->flags & ART_VEC_FLAGS_MASK;
    p[51] = (v->flags & ART_VEC_ISOLATED) ? v->isolated_sensor : 0u;
    art_put_f32(p + 52, v->parity_norm);
    art_put_u16(p + 56, v->sensor_mask);
    p[58] = v->reference_sensor;
    p[59] = 0; /* reserved */
    return art_serial_finish(out, ART_FRAME_VECTOR, ART_VECTOR_LEN);
}

/* ---- serial decode -------------------------------------------------------------------- */
/* Validate one complete frame at frame[0..len). On ART_OK sets type, payload, payload_len. */
static inline int art_serial_check(const uint8_t *frame, size_t len, uint8_t *type,
                                   const uint8_t **payload, uint16_t *payload_len) {
    if (len < ART_HEADER_LEN) return ART_E_SHORT;
    if (frame[0] != ART_SYNC0 || frame[1] != ART_SYNC1) return ART_E_SYNC;
    if (art_crc16_ccitt_false(frame, 6) != art_get_u16(frame + 6)) return ART_E_HEADER_CRC;
    uint16_t n = art_get_u16(frame + 4);
    if (n > ART_MAX_PAYLOAD_LEN) return ART_E_LENGTH;
    if (len < (size_t)ART_HEADER_LEN + n + ART_CRC_LEN) return ART_E_SHORT;
    if (art_crc32c(frame, ART_HEADER_LEN + n) != art_get_u32(frame + ART_HEADER_LEN + n))
        return ART_E_CRC;
    *type = frame[2];
    *payload = frame + ART_HEADER_LEN;
    *payload_len = n;
    return ART_OK;
}

/* Find the first valid frame in buf[0..len): returns its offset and sets *frame_len, or
 * returns -1 if none is complete (keep the bytes from the last sync and read more). */
static inline long art_serial_find(const uint8_t *buf, size_t len, size_t *frame_len) {
    for (size_t i = 0; i + 1 < len; i++) {
        uint8_t type;
        const uint8_t *payload;
        uint16_t n;
        if (buf[i] != ART_SYNC0 || buf[i + 1] != ART_SYNC1) continue;
        if (art_serial_check(buf + i, len - i, &type, &payload, &n) == ART_OK) {
            *frame_len = (size_t)ART_HEADER_LEN + n + ART_CRC_LEN;
            return (long)i;
        }
    }
    return -1;
}

/* since 1.2: the sensor id of a checked frame (header byte 3 of a type 0x41-0x45, else 0) */
static inline uint8_t art_serial_frame_sensor(const uint8_t *frame) {
    return (frame[2] >= 0x41u && frame[2] <= 0x45u) ? frame[3] : 0u;
}

/* A checked frame of type `want` or (want <= 0x05) its sensor variant want | 0x40. */
static inline int art_serial_payload(const uint8_t *frame, size_t len, uint8_t want,
                                     uint16_t min_len, const uint8_t **p) {
    uint8_t type;
    uint16_t n;
    int r = art_serial_check(frame, len, &type, p, &n);
    if (r != ART_OK) return r;
    if (type != want && !(want <= ART_FRAME_REQUEST && type == (want | ART_FRAME_SENSOR_BIT)))
        return ART_E_TYPE;
    if (n < min_len) return ART_E_LENGTH; /* longer is fine: newer minor versions append */
    return ART_OK;
}

static inline int art_serial_decode_output(const uint8_t *frame, size_t len, art_output_t *o) {
    const uint8_t *p;
    int r = art_serial_payload(frame, len, ART_FRAME_OUTPUT, ART_OUTPUT_LEN, &p);
    if (r != ART_OK) return r;
    o->sequence = art_get_u32(p);
    o->sample_index = art_get_u32(p + 4);
    o->acceleration_nms2 = art_i64(art_get_u64(p + 8));
    o->sigma = art_get_f32(p + 16);
    o->amplitude = art_get_f32(p + 20);
    o->flags = p[24] & ART_OUT_FLAGS_MASK;
    o->sensor = art_serial_frame_sensor(frame);
    return ART_OK;
}

static inline int art_serial_decode_health(const uint8_t *frame, size_t len, art_health_t *h) {
    const uint8_t *p;
    int r = art_serial_payload(frame, len, ART_FRAME_HEALTH, ART_HEALTH_LEN, &p);
    if (r != ART_OK) return r;
    h->state = p[0] & 0x0Fu;
    h->frames_ok = art_get_u32(p + 4);
    h->crc_failures = art_get_u32(p + 8);
    h->resyncs = art_get_u32(p + 12);
    h->gaps = art_get_u32(p + 16);
    h->samples_lost = art_get_u32(p + 20);
    h->duplicates = art_get_u32(p + 24);
    h->resets = art_get_u32(p + 28);
    /* 1.1 appends the counter; a 1.0 (32-byte) payload has none */
    h->has_windows_mismatch = art_get_u16(frame + 4) >= ART_HEALTH_MISMATCH_LEN;
    h->windows_mismatch = h->has_windows_mismatch ? art_get_u32(p + 32) : 0u;
    h->sensor = art_serial_frame_sensor(frame);
    return ART_OK;
}

/* A device on a multi-sensor link answers only Requests for its own sensor id (1.2):
 * compare art_serial_frame_sensor(frame) with it. */
static inline int art_serial_decode_request(const uint8_t *frame, size_t len, uint8_t *command) {
    const uint8_t *p;
    int r = art_serial_payload(frame, len, ART_FRAME_REQUEST, ART_REQUEST_LEN, &p);
    if (r != ART_OK) return r;
    *command = p[0];
    return ART_OK;
}

/* since 1.2: ART_E_LENGTH also for a correlation of -32768 or an isolated sensor > 15 */
static inline int art_serial_decode_vector(const uint8_t *frame, size_t len, art_vector_t *v) {
    const uint8_t *p;
    int r = art_serial_payload(frame, len, ART_FRAME_VECTOR, ART_VECTOR_LEN, &p);
    if (r != ART_OK) return r;
    v->sequence = art_get_u32(p);
    v->sample_index = art_get_u32(p + 4);
    for (int k = 0; k < 3; k++) {
        v->acceleration_nms2[k] = art_i64(art_get_u64(p + 8 + 8 * k));
        v->sigma[k] = art_get_f32(p + 32 + 4 * k);
        v->correlation[k] = art_i16(art_get_u16(p + 44 + 2 * k));
        if (v->correlation[k] < -ART_CORRELATION_SCALE) return ART_E_LENGTH;
    }
    v->flags = p[50] & ART_VEC_FLAGS_MASK;
    v->isolated_sensor = (v->flags & ART_VEC_ISOLATED) ? p[51] : 0u;
    if (v->isolated_sensor >= ART_VEC_MAX_SENSORS) return ART_E_LENGTH;
    v->parity_norm = art_get_f32(p + 52);
    v->sensor_mask = art_get_u16(p + 56);
    v->reference_sensor = p[58];
    return ART_OK;
}

/* ---- CAN encode (payload only; the id is base_id + offset) --------------------------- */
/* E2E counters: one per id, 0 after reset, +1 (mod 16) per logical frame; every sample
 * message is a logical frame of its own. TIME_VALID and the device time are not carried
 * on CAN; reserved bits are sent as 0. */
/* Classic: one sample per 8-byte message. counter = E2E counter (+1 per message). */
static inline void art_can_encode_sample(uint8_t data[8], uint8_t counter, uint16_t index16,
                                         uint8_t status, int32_t angle) {
    data[1] = (uint8_t)((counter & 0x0Fu) | (status & 0x07u) << 4);
    art_put_u16(data + 2, index16);
    art_put_u32(data + 4, (uint32_t)angle);
    data[0] = art_e2e_crc(ART_CAN_SAMPLES, data, 8);
}

/* FD: 1..14 samples per 64-byte message. Returns the number of samples used (n, or 14 if
 * n > 14: send the rest in the next message), or 0 if n == 0: then nothing is encoded and
 * nothing must be sent (a receiver drops SampleCount 0). */
static inline uint8_t art_can_encode_samples_fd(uint8_t data[64], uint8_t counter,
                                                uint16_t index16, uint8_t status,
                                                const int32_t *angles, uint8_t n) {
    if (n == 0) return 0;
    if (n > ART_CAN_FD_SAMPLES) n = ART_CAN_FD_SAMPLES;
    memset(data, 0, 64);
    data[1] = (uint8_t)((counter & 0x0Fu) | (status & 0x07u) << 4);
    art_put_u16(data + 2, index16);
    data[4] = n;
    for (uint8_t k = 0; k < n; k++) art_put_u32(data + 8 + 4u * k, (uint32_t)angles[k]);
    data[0] = art_e2e_crc(ART_CAN_SAMPLES_FD, data, 64);
    return n;
}

/* Device info = three classic messages, sent back to back with the same counter.
 * Returns ART_OK, or ART_E_RANGE (nothing encoded) if sample_format >= 16: SampleFormat
 * has 4 bits on CAN, so such formats cannot be sent on CAN. */
static inline int art_can_encode_device_info(uint8_t identity[8], uint8_t timing[8],
                                             uint8_t scale[8], uint8_t counter,
                                             const art_device_info_t *info) {
    if (info->sample_format > 0x0Fu) return ART_E_RANGE;
    counter &= 0x0Fu;
    identity[1] = (uint8_t)(counter | (info->flags & 0x03u) << 4);
    identity[2] = info->protocol_major;
    identity[3] = info->protocol_minor;
    art_put_u32(identity + 4, info->device_serial);
    identity[0] = art_e2e_crc(ART_CAN_INFO_IDENTITY, identity, 8);

    timing[1] = (uint8_t)(counter | (info->sample_format & 0x0Fu) << 4);
    art_put_u32(timing + 2, info->sample_interval_ns);
    art_put_u16(timing + 6, (uint16_t)info->next_sample_index);
    timing[0] = art_e2e_crc(ART_CAN_INFO_TIMING, timing, 8);

    memset(scale, 0, 8);
    scale[1] = counter;
    art_put_u32(scale + 2, info->angle_lsb_frad);
    scale[6] = info->sensor; /* since 1.2: Sensor, bits 48-55 */
    scale[0] = art_e2e_crc(ART_CAN_INFO_SCALE, scale, 8);
    return ART_OK;
}

/* ---- CAN decode ------------------------------------------------------------------------ */
static inline int art_can_check(uint8_t offset, const uint8_t *data, size_t len) {
    size_t want = offset == ART_CAN_SAMPLES_FD ? 64u : 8u;
    if (len != want) return ART_E_LENGTH;
    return art_e2e_crc(offset, data, len) == data[0] ? ART_OK : ART_E_CRC;
}

static inline int art_can_decode_output(const uint8_t accel[8], const uint8_t quality[8],
                                        const uint8_t swing[8], art_output_t *o) {
    if (art_can_check(ART_CAN_OUTPUT_ACCEL, accel, 8) || art_can_check(ART_CAN_OUTPUT_QUALITY,
        quality, 8) || art_can_check(ART_CAN_OUTPUT_SWING, swing, 8))
        return ART_E_CRC;
    if ((accel[1] & 0x0Fu) != (quality[1] & 0x0Fu) || (accel[1] & 0x0Fu) != (swing[1] & 0x0Fu))
        return ART_E_COUNTER;
    uint64_t raw = art_get_u64(accel) >> 16; /* bits 16..63: int48 */
    if (raw & (1ull << 47)) raw |= 0xFFFF000000000000ull;
    o->acceleration_nms2 = art_i64(raw);
    o->flags = (uint8_t)(accel[1] >> 4 | (quality[1] & ART_CAN_MODEL_PART)); /* bit 4 */
    o->sigma = art_get_f32(quality + 2);
    o->sequence = art_get_u16(quality + 6);
    o->amplitude = art_get_f32(swing + 2);
    o->sample_index = art_get_u16(swing + 6);
    o->sensor = 0; /* not on the wire: the base id is the sensor */
    return ART_OK;
}

/* Whether a Health has a third part, ART_HealthModel (since 1.1). */
static inline int art_can_health_has_model(const uint8_t samples[8]) {
    return (samples[1] & ART_CAN_MODEL_PART) != 0;
}

/* Health from its two mandatory parts, ART_HealthLink + ART_HealthSamples (the 1.0 call:
 * an announced ART_HealthModel is not read here; has_windows_mismatch = 0). */
static inline int art_can_decode_health(const uint8_t link[8], const uint8_t samples[8],
                                        art_health_t *h) {
    if (art_can_check(ART_CAN_HEALTH_LINK, link, 8) ||
        art_can_check(ART_CAN_HEALTH_SAMPLES, samples, 8))
        return ART_E_CRC;
    if ((link[1] & 0x0Fu) != (samples[1] & 0x0Fu)) return ART_E_COUNTER;
    h->state = link[1] >> 4;
    h->frames_ok = art_get_u16(link + 2);
    h->crc_failures = art_get_u16(link + 4);
    h->resyncs = art_get_u16(link + 6);
    h->gaps = art_get_u16(samples + 2);
    h->samples_lost = art_get_u16(samples + 4);
    h->duplicates = samples[6];
    h->resets = samples[7];
    h->has_windows_mismatch = 0;
    h->windows_mismatch = 0;
    h->sensor = 0; /* not on the wire: the base id is the sensor */
    return ART_OK;
}

/* Health with its optional part: model = ART_HealthModel's payload, needed only when
 * ART_HealthSamples announces it (may be NULL otherwise; ART_E_SHORT if announced and NULL).
 * The parts may have arrived in any order; they must carry the same counter. */
static inline int art_can_decode_health_model(const uint8_t link[8], const uint8_t samples[8],
                                              const uint8_t *model, art_health_t *h) {
    int r = art_can_decode_health(link, samples, h);
    if (r != ART_OK || !art_can_health_has_model(samples)) return r;
    if (!model) return ART_E_SHORT;
    if (art_can_check(ART_CAN_HEALTH_MODEL, model, 8)) return ART_E_CRC;
    if ((model[1] & 0x0Fu) != (link[1] & 0x0Fu)) return ART_E_COUNTER;
    h->has_windows_mismatch = 1;
    h->windows_mismatch = art_get_u32(model + 2);
    return ART_OK;
}

static inline int art_can_decode_request(const uint8_t data[8], uint8_t *command) {
    int r = art_can_check(ART_CAN_REQUEST, data, 8);
    if (r != ART_OK) return r;
    *command = data[2];
    return ART_OK;
}

/* ---- CAN Vector block (since 1.2) ------------------------------------------------------ */
#define ART_CAN_ACCEL48_MAX 0x00007FFFFFFFFFFFll
static inline void art_can_vector_finish(uint8_t data[8], uint8_t offset) {
    data[0] = art_e2e_crc((uint8_t)(ART_CAN_VECTOR_DATA_ID + offset), data, 8);
}
/* Encode the 8 parts (parts[k] goes to vector_base_id + k, sent in order, same counter). An
 * acceleration outside int48 is saturated and ART_VEC_FAULT set, as for Output. */
static inline void art_can_encode_vector(uint8_t parts[ART_CAN_VECTOR_PARTS][8], uint8_t counter,
                                         const art_vector_t *v) {
    uint8_t flags = v->flags & ART_VEC_FLAGS_MASK;
    int64_t a[3];
    for (int k = 0; k < 3; k++) {
        a[k] = v->acceleration_nms2[k];
        if (a[k] > ART_CAN_ACCEL48_MAX) a[k] = ART_CAN_ACCEL48_MAX, flags |= ART_VEC_FAULT;
        if (a[k] < -ART_CAN_ACCEL48_MAX - 1) a[k] = -ART_CAN_ACCEL48_MAX - 1, flags |= ART_VEC_FAULT;
    }
    counter &= 0x0Fu;
    memset(parts, 0, ART_CAN_VECTOR_PARTS * 8);
    for (int k = 0; k < 3; k++) {
        uint64_t raw = (uint64_t)a[k] & 0x0000FFFFFFFFFFFFull;
        for (int b = 0; b < 6; b++) parts[k][2 + b] = (uint8_t)(raw >> (8 * b));
        art_put_f32(parts[3 + k] + 2, v->sigma[k]);
        art_put_u16(parts[3 + k] + 6, (uint16_t)v->correlation[k]);
        parts[k][1] = parts[3 + k][1] = counter;
    }
    parts[0][1] = (uint8_t)(counter | (flags & 0x0Fu) << 4); /* Degraded..ParityFault */
    art_put_f32(parts[6] + 2, v->parity_norm);
    art_put_u16(parts[6] + 6, (uint16_t)v->sequence);
    parts[6][1] = counter;
    parts[7][1] = (uint8_t)(counter | ((flags & ART_VEC_ISOLATED) ? 0x10u : 0u));
    art_put_u16(parts[7] + 2, (uint16_t)v->sample_index);
    art_put_u16(parts[7] + 4, v->sensor_mask);
    parts[7][6] = (flags & ART_VEC_ISOLATED) ? v->isolated_sensor : 0u;
    parts[7][7] = v->reference_sensor;
    for (uint8_t k = 0; k < ART_CAN_VECTOR_PARTS; k++) art_can_vector_finish(parts[k], k);
}

/* Decode the 8 parts (parts[k] = payload received at vector_base_id + k, any arrival order).
 * ART_E_CRC, ART_E_COUNTER (parts of different counters), ART_E_LENGTH (correlation -32768
 * or isolated sensor > 15). */
static inline int art_can_decode_vector(const uint8_t parts[ART_CAN_VECTOR_PARTS][8],
                                        art_vector_t *v) {
    for (uint8_t k = 0; k < ART_CAN_VECTOR_PARTS; k++) {
        if (art_e2e_crc((uint8_t)(ART_CAN_VECTOR_DATA_ID + k), parts[k], 8) != parts[k][0])
            return ART_E_CRC;
        if ((parts[k][1] & 0x0Fu) != (parts[0][1] & 0x0Fu)) return ART_E_COUNTER;
    }
    for (int k = 0; k < 3; k++) {
        uint64_t raw = art_get_u64(parts[k]) >> 16; /* bits 16..63: int48 */
        if (raw & (1ull << 47)) raw |= 0xFFFF000000000000ull;
        v->acceleration_nms2[k] = art_i64(raw);
        v->sigma[k] = art_get_f32(parts[3 + k] + 2);
        v->correlation[k] = art_i16(art_get_u16(parts[3 + k] + 6));
        if (v->correlation[k] < -ART_CORRELATION_SCALE) return ART_E_LENGTH;
    }
    v->flags = (uint8_t)(parts[0][1] >> 4 | (parts[7][1] & 0x10u));
    v->parity_norm = art_get_f32(parts[6] + 2);
    v->sequence = art_get_u16(parts[6] + 6);
    v->sample_index = art_get_u16(parts[7] + 2);
    v->sensor_mask = art_get_u16(parts[7] + 4);
    v->isolated_sensor = (v->flags & ART_VEC_ISOLATED) ? parts[7][6] : 0u;
    if (v->isolated_sensor >= ART_VEC_MAX_SENSORS) return ART_E_LENGTH;
    v->reference_sensor = parts[7][7];
    return ART_OK;
}

#endif /* ACCEL_RT_PROTO_H */
