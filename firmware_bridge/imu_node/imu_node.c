/* rockwalk IMU node frame packing; see imu_node.h and imu_node.dbc. */
#include "imu_node.h"

#include <math.h>

uint8_t imu_crc8_update(uint8_t crc, const uint8_t *p, size_t n)
{
    while (n--) {
        crc ^= *p++;
        for (int i = 0; i < 8; i++)
            crc = (uint8_t)((crc & 0x80u) ? ((unsigned)crc << 1 ^ 0x1Du) : ((unsigned)crc << 1));
    }
    return crc;
}

uint8_t imu_crc8(const uint8_t *p, size_t n) { return imu_crc8_update(0xFFu, p, n) ^ 0xFFu; }

uint16_t imu_crc16_update(uint16_t crc, const uint8_t *p, size_t n)
{
    while (n--) {
        crc ^= (uint16_t)(*p++) << 8;
        for (int i = 0; i < 8; i++)
            crc = (uint16_t)((crc & 0x8000u) ? ((unsigned)crc << 1 ^ 0x1021u) : ((unsigned)crc << 1));
    }
    return crc;
}

uint16_t imu_crc16(const uint8_t *p, size_t n) { return imu_crc16_update(0xFFFFu, p, n); }

int32_t imu_quantize(float x, float lsb, int32_t lo, int32_t hi, int *clipped)
{
    float v = x * lsb;
    int32_t r;
    if (v != v) {
        *clipped |= 1;
        return 0;
    }
    if (v >= 2147483520.0f) {
        *clipped |= 1;
        return hi;
    }
    if (v <= -2147483520.0f) {
        *clipped |= 1;
        return lo;
    }
    r = (int32_t)lroundf(v);
    if (r > hi) {
        *clipped |= 1;
        return hi;
    }
    if (r < lo) {
        *clipped |= 1;
        return lo;
    }
    return r;
}

void imu_sample_from_si(imu_sample_t *s, uint8_t seq, uint32_t t_us, const float quat[4],
                        const float gyro[3], const float accel[3], float temp_c, uint8_t status,
                        uint8_t calib)
{
    int qc = 0, sc = 0, tc = 0;
    for (int i = 0; i < 4; i++)
        s->quat[i] = (int16_t)imu_quantize(quat[i], IMU_LSB_QUAT, -32768, 32767, &qc);
    for (int i = 0; i < 3; i++) {
        s->gyro[i] = (int16_t)imu_quantize(gyro[i], IMU_LSB_GYRO, -32768, 32767, &sc);
        s->accel[i] = (int16_t)imu_quantize(accel[i], IMU_LSB_ACCEL, -32768, 32767, &sc);
    }
    s->temp = (int8_t)imu_quantize(temp_c, 1.0f, -128, 127, &tc);
    if (sc) status |= IMU_ST_SATURATED;
    if (qc) status &= (uint8_t)~IMU_ST_FUSION_OK;
    s->seq = seq;
    s->t_us = t_us;
    s->status = status;
    s->calib = calib;
}

uint16_t imu_frame_id(uint8_t node_id, enum imu_msg msg)
{
    return (uint16_t)(IMU_BASE_ID + IMU_NODE_STRIDE * node_id + (unsigned)msg);
}

static void put16(uint8_t *p, int16_t v)
{
    uint16_t u = (uint16_t)v;
    p[0] = (uint8_t)(u & 0xFFu);
    p[1] = (uint8_t)(u >> 8);
}

static void put32(uint8_t *p, uint32_t u)
{
    for (int i = 0; i < 4; i++) p[i] = (uint8_t)(u >> (8 * i));
}

static int16_t get16(const uint8_t *p) { return (int16_t)(uint16_t)(p[0] | (p[1] << 8)); }

static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static uint8_t frame_crc8(uint16_t id, const uint8_t *d)
{
    uint8_t idb[2] = {(uint8_t)(id & 0xFFu), (uint8_t)(id >> 8)};
    uint8_t c = imu_crc8_update(0xFFu, idb, 2);
    return imu_crc8_update(c, d, 7) ^ 0xFFu;
}

int imu_pack(const imu_sample_t *s, uint8_t node_id, imu_frame_t out[IMU_FRAMES_PER_SAMPLE])
{
    if (!s || !out || node_id >= IMU_MAX_NODES) return IMU_E_ARG;
    for (unsigned k = 0; k < IMU_FRAMES_PER_SAMPLE; k++) {
        out[k].id = imu_frame_id(node_id, (enum imu_msg)k);
        out[k].len = 8;
        for (int i = 0; i < 8; i++) out[k].data[i] = 0;
        out[k].data[0] = s->seq;
    }
    uint8_t *d = out[IMU_MSG_TIME].data;
    put32(d + 1, s->t_us);
    d[5] = s->status;
    d[6] = (uint8_t)s->temp;
    for (int i = 0; i < 3; i++) {
        put16(out[IMU_MSG_GYRO].data + 1 + 2 * i, s->gyro[i]);
        put16(out[IMU_MSG_ACCEL].data + 1 + 2 * i, s->accel[i]);
    }
    put16(out[IMU_MSG_QUAT_WX].data + 1, s->quat[0]);
    put16(out[IMU_MSG_QUAT_WX].data + 3, s->quat[1]);
    out[IMU_MSG_QUAT_WX].data[5] = s->calib;
    out[IMU_MSG_QUAT_WX].data[6] = 0; /* RESERVED */
    put16(out[IMU_MSG_QUAT_YZ].data + 1, s->quat[2]);
    put16(out[IMU_MSG_QUAT_YZ].data + 3, s->quat[3]);
    uint16_t g = imu_crc16_update(0xFFFFu, &s->seq, 1);
    for (unsigned k = 0; k < 4; k++) g = imu_crc16_update(g, out[k].data + 1, 6);
    g = imu_crc16_update(g, out[IMU_MSG_QUAT_YZ].data + 1, 4);
    out[IMU_MSG_QUAT_YZ].data[5] = (uint8_t)(g & 0xFFu);
    out[IMU_MSG_QUAT_YZ].data[6] = (uint8_t)(g >> 8);
    for (unsigned k = 0; k < IMU_FRAMES_PER_SAMPLE; k++)
        out[k].data[7] = frame_crc8(out[k].id, out[k].data);
    return IMU_OK;
}

int imu_pack_fd(const imu_sample_t *s, uint8_t node_id, imu_fd_frame_t *out)
{
    if (!s || !out || node_id >= IMU_MAX_NODES) return IMU_E_ARG;
    uint8_t *d = out->data;
    out->id = imu_frame_id(node_id, IMU_MSG_FD);
    out->len = IMU_FD_LEN;
    for (unsigned i = 0; i < IMU_FD_LEN; i++) d[i] = 0;
    d[0] = s->seq;
    put32(d + 1, s->t_us);
    d[5] = s->status;
    d[6] = (uint8_t)s->temp;
    d[7] = s->calib;
    for (int i = 0; i < 4; i++) put16(d + 8 + 2 * i, s->quat[i]);
    for (int i = 0; i < 3; i++) {
        put16(d + 16 + 2 * i, s->gyro[i]);
        put16(d + 22 + 2 * i, s->accel[i]);
    }
    uint8_t idb[2] = {(uint8_t)(out->id & 0xFFu), (uint8_t)(out->id >> 8)};
    uint16_t c = imu_crc16_update(imu_crc16_update(0xFFFFu, idb, 2), d, 30);
    d[30] = (uint8_t)(c & 0xFFu);
    d[31] = (uint8_t)(c >> 8);
    return IMU_OK;
}

static int split_id(uint16_t id, uint8_t *node, unsigned *msg)
{
    if (id < IMU_BASE_ID || id >= IMU_BASE_ID + IMU_NODE_STRIDE * IMU_MAX_NODES) return IMU_E_ID;
    *node = (uint8_t)((id - IMU_BASE_ID) / IMU_NODE_STRIDE);
    *msg = (id - IMU_BASE_ID) % IMU_NODE_STRIDE;
    return IMU_OK;
}

int imu_unpack(const imu_frame_t in[IMU_FRAMES_PER_SAMPLE], imu_sample_t *s, uint8_t *node_id)
{
    const imu_frame_t *f[IMU_FRAMES_PER_SAMPLE] = {0};
    uint8_t node = 0xFF;
    if (!in || !s) return IMU_E_ARG;
    for (unsigned k = 0; k < IMU_FRAMES_PER_SAMPLE; k++) {
        uint8_t nd;
        unsigned msg;
        if (split_id(in[k].id, &nd, &msg) != IMU_OK || msg >= IMU_FRAMES_PER_SAMPLE) return IMU_E_ID;
        if (node != 0xFF && nd != node) return IMU_E_ID;
        if (f[msg]) return IMU_E_ID;
        node = nd;
        if (in[k].len != 8) return IMU_E_LEN;
        if (frame_crc8(in[k].id, in[k].data) != in[k].data[7]) return IMU_E_CRC;
        f[msg] = &in[k];
    }
    uint8_t seq = f[0]->data[0];
    for (unsigned k = 1; k < IMU_FRAMES_PER_SAMPLE; k++)
        if (f[k]->data[0] != seq) return IMU_E_SEQ;
    uint16_t g = imu_crc16_update(0xFFFFu, &seq, 1);
    for (unsigned k = 0; k < 4; k++) g = imu_crc16_update(g, f[k]->data + 1, 6);
    g = imu_crc16_update(g, f[4]->data + 1, 4);
    if (g != (uint16_t)(f[4]->data[5] | (f[4]->data[6] << 8))) return IMU_E_GROUP;
    s->seq = seq;
    s->t_us = get32(f[0]->data + 1);
    s->status = f[0]->data[5];
    s->temp = (int8_t)f[0]->data[6];
    for (int i = 0; i < 3; i++) {
        s->gyro[i] = get16(f[1]->data + 1 + 2 * i);
        s->accel[i] = get16(f[2]->data + 1 + 2 * i);
    }
    s->quat[0] = get16(f[3]->data + 1);
    s->quat[1] = get16(f[3]->data + 3);
    s->calib = f[3]->data[5];
    s->quat[2] = get16(f[4]->data + 1);
    s->quat[3] = get16(f[4]->data + 3);
    if (node_id) *node_id = node;
    return IMU_OK;
}

int imu_unpack_fd(const imu_fd_frame_t *in, imu_sample_t *s, uint8_t *node_id)
{
    uint8_t node;
    unsigned msg;
    if (!in || !s) return IMU_E_ARG;
    if (split_id(in->id, &node, &msg) != IMU_OK || msg != IMU_MSG_FD) return IMU_E_ID;
    if (in->len != IMU_FD_LEN) return IMU_E_LEN;
    const uint8_t *d = in->data;
    uint8_t idb[2] = {(uint8_t)(in->id & 0xFFu), (uint8_t)(in->id >> 8)};
    uint16_t c = imu_crc16_update(imu_crc16_update(0xFFFFu, idb, 2), d, 30);
    if (c != (uint16_t)(d[30] | (d[31] << 8))) return IMU_E_CRC;
    s->seq = d[0];
    s->t_us = get32(d + 1);
    s->status = d[5];
    s->temp = (int8_t)d[6];
    s->calib = d[7];
    for (int i = 0; i < 4; i++) s->quat[i] = get16(d + 8 + 2 * i);
    for (int i = 0; i < 3; i++) {
        s->gyro[i] = get16(d + 16 + 2 * i);
        s->accel[i] = get16(d + 22 + 2 * i);
    }
    if (node_id) *node_id = node;
    return IMU_OK;
}

void imu_node_init(imu_node_t *n, uint8_t node_id)
{
    n->node_id = node_id;
    n->seq = 0;
    n->boot_left = IMU_BOOT_SAMPLES;
}

int imu_node_pack(imu_node_t *n, imu_sample_t *s, imu_frame_t out[IMU_FRAMES_PER_SAMPLE])
{
    s->seq = n->seq++;
    if (n->boot_left) {
        s->status |= IMU_ST_BOOT;
        n->boot_left--;
    } else {
        s->status &= (uint8_t)~IMU_ST_BOOT;
    }
    return imu_pack(s, n->node_id, out);
}
