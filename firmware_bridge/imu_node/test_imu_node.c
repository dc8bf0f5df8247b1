/* Host unit tests of the IMU node library on the shared vectors (vectors.json): every vector is
 * quantised from its SI input and packed bit-exactly, unpacked back, and tampered frames are
 * rejected. A small JSON reader (static pool, no heap) reads the vectors. Prints "N passed, N
 * failed" and exits non-zero on any failure. Usage: test_imu_node [vectors.json] */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "imu_node.h"

/* ---- a minimal JSON reader ------------------------------------------------------------- */
enum jtype { J_NULL, J_BOOL, J_NUM, J_STR, J_ARR, J_OBJ };
typedef struct {
    enum jtype t;
    double num;
    const char *s; /* string value (not terminated) */
    int slen;
    const char *key;
    int keylen;
    int child; /* first child, -1 */
    int next;  /* next sibling, -1 */
    int n;     /* children */
} jnode;

#define JMAX 40000
static jnode J[JMAX];
static int jcount;
static char text[1 << 21];
static const char *jp;

static void ws(void) { while (*jp == ' ' || *jp == '\n' || *jp == '\r' || *jp == '\t') jp++; }

static int jnew(enum jtype t)
{
    if (jcount >= JMAX) { fprintf(stderr, "json: too many nodes\n"); exit(2); }
    J[jcount] = (jnode){t, 0, 0, 0, 0, 0, -1, -1, 0};
    return jcount++;
}

static int jstring(const char **s, int *len)
{
    if (*jp != '"') return -1;
    *s = ++jp;
    while (*jp && *jp != '"') jp += (*jp == '\\') ? 2 : 1;
    if (*jp != '"') return -1;
    *len = (int)(jp - *s);
    jp++;
    return 0;
}

static int jvalue(void)
{
    ws();
    int id;
    if (*jp == '{' || *jp == '[') {
        int obj = *jp == '{';
        id = jnew(obj ? J_OBJ : J_ARR);
        jp++;
        ws();
        int last = -1;
        char close = obj ? '}' : ']';
        while (*jp && *jp != close) {
            const char *k = 0;
            int kl = 0;
            if (obj) {
                ws();
                if (jstring(&k, &kl)) return -1;
                ws();
                if (*jp++ != ':') return -1;
            }
            int c = jvalue();
            if (c < 0) return -1;
            J[c].key = k;
            J[c].keylen = kl;
            if (last < 0) J[id].child = c; else J[last].next = c;
            last = c;
            J[id].n++;
            ws();
            if (*jp == ',') jp++;
            ws();
        }
        if (*jp != close) return -1;
        jp++;
        return id;
    }
    if (*jp == '"') {
        id = jnew(J_STR);
        return jstring(&J[id].s, &J[id].slen) ? -1 : id;
    }
    if (!strncmp(jp, "true", 4) || !strncmp(jp, "false", 5)) {
        id = jnew(J_BOOL);
        J[id].num = *jp == 't';
        jp += *jp == 't' ? 4 : 5;
        return id;
    }
    if (!strncmp(jp, "null", 4)) { jp += 4; return jnew(J_NULL); }
    char *end;
    double v = strtod(jp, &end);
    if (end == jp) return -1;
    jp = end;
    id = jnew(J_NUM);
    J[id].num = v;
    return id;
}

static int jget(int obj, const char *key)
{
    if (obj < 0) return -1;
    for (int c = J[obj].child; c >= 0; c = J[c].next)
        if (J[c].key && (int)strlen(key) == J[c].keylen && !strncmp(J[c].key, key, J[c].keylen))
            return c;
    return -1;
}

static int jat(int arr, int i)
{
    int c = arr < 0 ? -1 : J[arr].child;
    while (c >= 0 && i--) c = J[c].next;
    return c;
}

static double jnum(int node) { return node < 0 ? NAN : J[node].num; }
static double jfield(int obj, const char *key) { return jnum(jget(obj, key)); }
static double jidx(int obj, const char *key, int i) { return jnum(jat(jget(obj, key), i)); }

static int hexbytes(int strnode, uint8_t *out, int max)
{
    if (strnode < 0 || J[strnode].t != J_STR || J[strnode].slen % 2 || J[strnode].slen / 2 > max)
        return -1;
    for (int i = 0; i < J[strnode].slen / 2; i++) {
        unsigned b;
        char h[3] = {J[strnode].s[2 * i], J[strnode].s[2 * i + 1], 0};
        if (sscanf(h, "%2x", &b) != 1) return -1;
        out[i] = (uint8_t)b;
    }
    return J[strnode].slen / 2;
}

/* ---- test harness ---------------------------------------------------------------------- */
static int passed, failed;

#define CHECK(cond, ...)                                              \
    do {                                                              \
        if (cond) { passed++; } else {                                \
            failed++;                                                 \
            fprintf(stderr, "FAIL %s:%d: ", __FILE__, __LINE__);      \
            fprintf(stderr, __VA_ARGS__);                             \
            fprintf(stderr, "\n");                                    \
        }                                                             \
    } while (0)

static int same_sample(const imu_sample_t *a, const imu_sample_t *b)
{
    if (a->seq != b->seq || a->t_us != b->t_us || a->temp != b->temp || a->status != b->status ||
        a->calib != b->calib)
        return 0;
    for (int i = 0; i < 4; i++) if (a->quat[i] != b->quat[i]) return 0;
    for (int i = 0; i < 3; i++) if (a->gyro[i] != b->gyro[i] || a->accel[i] != b->accel[i]) return 0;
    return 1;
}

static void test_crc(int root)
{
    const char *names[2] = {"crc8_j1850", "crc16_ccitt_false"};
    int crc = jget(root, "crc");
    for (int k = 0; k < 2; k++) {
        int arr = jget(crc, names[k]);
        CHECK(arr >= 0 && J[arr].n > 0, "no %s check values", names[k]);
        for (int i = 0; arr >= 0 && i < J[arr].n; i++) {
            uint8_t buf[64];
            int e = jat(arr, i);
            int n = hexbytes(jget(e, "data"), buf, 64);
            unsigned want = (unsigned)jfield(e, "crc");
            unsigned got = k ? imu_crc16(buf, (size_t)n) : imu_crc8(buf, (size_t)n);
            CHECK(n >= 0 && got == want, "%s #%d: got 0x%X want 0x%X", names[k], i, got, want);
        }
    }
}

static void test_vector(int v)
{
    char name[64] = {0};
    int nm = jget(v, "name");
    memcpy(name, J[nm].s, J[nm].slen < 63 ? (size_t)J[nm].slen : 63);
    int in = jget(v, "input"), raw = jget(v, "raw");
    uint8_t node = (uint8_t)jfield(v, "node_id");
    float q[4], g[3], a[3];
    for (int i = 0; i < 4; i++) q[i] = (float)jidx(in, "quat", i);
    for (int i = 0; i < 3; i++) {
        g[i] = (float)jidx(in, "gyro", i);
        a[i] = (float)jidx(in, "accel", i);
    }
    imu_sample_t s, want, back;
    imu_sample_from_si(&s, (uint8_t)jfield(in, "seq"), (uint32_t)jfield(in, "t_us"), q, g, a,
                       (float)jfield(in, "temp_c"), (uint8_t)jfield(in, "status"),
                       (uint8_t)jfield(in, "calib"));
    want.seq = (uint8_t)jfield(raw, "seq");
    want.t_us = (uint32_t)jfield(raw, "t_us");
    for (int i = 0; i < 4; i++) want.quat[i] = (int16_t)jidx(raw, "quat", i);
    for (int i = 0; i < 3; i++) {
        want.gyro[i] = (int16_t)jidx(raw, "gyro", i);
        want.accel[i] = (int16_t)jidx(raw, "accel", i);
    }
    want.temp = (int8_t)jfield(raw, "temp");
    want.status = (uint8_t)jfield(raw, "status");
    want.calib = (uint8_t)jfield(raw, "calib");
    CHECK(same_sample(&s, &want), "%s: quantisation differs from the vector's raw values", name);

    imu_frame_t f[IMU_FRAMES_PER_SAMPLE], ref[IMU_FRAMES_PER_SAMPLE];
    CHECK(imu_pack(&want, node, f) == IMU_OK, "%s: pack failed", name);
    int frames = jget(v, "frames");
    CHECK(frames >= 0 && J[frames].n == (int)IMU_FRAMES_PER_SAMPLE, "%s: vector needs 5 frames", name);
    for (int k = 0; k < (int)IMU_FRAMES_PER_SAMPLE; k++) {
        int e = jat(frames, k);
        ref[k].id = (uint16_t)jfield(e, "id");
        ref[k].len = (uint8_t)hexbytes(jget(e, "data"), ref[k].data, 8);
        CHECK(f[k].id == ref[k].id && f[k].len == ref[k].len &&
                  !memcmp(f[k].data, ref[k].data, 8),
              "%s: frame %d (id 0x%03X) differs from the vector", name, k, f[k].id);
    }
    uint8_t nd = 0xEE;
    CHECK(imu_unpack(ref, &back, &nd) == IMU_OK && same_sample(&back, &want) && nd == node,
          "%s: unpack of the vector's frames", name);

    /* any single flipped bit is caught by the frame CRC */
    for (int k = 0; k < (int)IMU_FRAMES_PER_SAMPLE; k++) {
        imu_frame_t t[IMU_FRAMES_PER_SAMPLE];
        memcpy(t, ref, sizeof t);
        t[k].data[(k * 3 + want.seq) % 8] ^= (uint8_t)(1u << (k % 8));
        CHECK(imu_unpack(t, &back, &nd) == IMU_E_CRC, "%s: bit flip in frame %d not caught", name, k);
    }
    imu_frame_t t[IMU_FRAMES_PER_SAMPLE];
    memcpy(t, ref, sizeof t);
    t[2].len = 6;
    CHECK(imu_unpack(t, &back, &nd) == IMU_E_LEN, "%s: truncated frame not caught", name);

    imu_fd_frame_t fd, fdref;
    CHECK(imu_pack_fd(&want, node, &fd) == IMU_OK, "%s: pack_fd", name);
    int fe = jget(v, "fd");
    fdref.id = (uint16_t)jfield(fe, "id");
    fdref.len = (uint8_t)hexbytes(jget(fe, "data"), fdref.data, IMU_FD_LEN);
    CHECK(fd.id == fdref.id && fd.len == fdref.len && !memcmp(fd.data, fdref.data, IMU_FD_LEN),
          "%s: FD frame differs from the vector", name);
    CHECK(imu_unpack_fd(&fdref, &back, &nd) == IMU_OK && same_sample(&back, &want),
          "%s: unpack_fd", name);
    fdref.data[12] ^= 0x40;
    CHECK(imu_unpack_fd(&fdref, &back, &nd) == IMU_E_CRC, "%s: FD bit flip not caught", name);
}

static void test_mixed_samples(void)
{
    imu_sample_t a = {0}, b = {0}, out;
    imu_frame_t fa[5], fb[5], mix[5];
    a.seq = b.seq = 9;
    a.quat[0] = 16384;
    b.quat[0] = 16000;
    b.gyro[1] = 77;
    imu_pack(&a, 1, fa);
    imu_pack(&b, 1, fb);
    memcpy(mix, fa, sizeof mix);
    mix[1] = fb[1]; /* same seq, another sample's gyro frame: only the group check sees it */
    CHECK(imu_unpack(mix, &out, 0) == IMU_E_GROUP, "frames of two samples with equal seq");
    b.seq = 10;
    imu_pack(&b, 1, fb);
    mix[1] = fb[1];
    CHECK(imu_unpack(mix, &out, 0) == IMU_E_SEQ, "frames of two samples with different seq");
    imu_pack(&a, 2, fb);
    mix[1] = fb[1];
    CHECK(imu_unpack(mix, &out, 0) == IMU_E_ID, "frames of two nodes");
    CHECK(imu_pack(&a, IMU_MAX_NODES, fa) == IMU_E_ARG, "node id out of range is refused");
    /* frames may arrive in any order */
    imu_pack(&a, 1, fa);
    imu_frame_t rev[5];
    for (int k = 0; k < 5; k++) rev[k] = fa[4 - k];
    CHECK(imu_unpack(rev, &out, 0) == IMU_OK && same_sample(&out, &a), "reordered frames");
}

static void test_node_state(void)
{
    imu_node_t n;
    imu_sample_t s = {0};
    imu_frame_t f[5];
    imu_node_init(&n, 3);
    int boots = 0, seq_ok = 1;
    for (int i = 0; i < 300; i++) {
        s.status = IMU_ST_GYRO_OK;
        imu_node_pack(&n, &s, f);
        boots += (s.status & IMU_ST_BOOT) != 0;
        seq_ok &= s.seq == (uint8_t)i && f[0].data[0] == (uint8_t)i && f[0].id == 0x130;
    }
    CHECK(boots == (int)IMU_BOOT_SAMPLES, "ST_BOOT in %d samples after reset", boots);
    CHECK(seq_ok, "sequence counter counts mod 256");
}

static void test_quantize_edges(void)
{
    int c = 0;
    float q[4] = {NAN, 0, 0, 0}, g[3] = {INFINITY, -INFINITY, 0}, a[3] = {0, 0, 0};
    imu_sample_t s;
    imu_sample_from_si(&s, 0, 0, q, g, a, 20.0f, IMU_ST_FUSION_OK | IMU_ST_GYRO_OK, 0);
    CHECK(s.quat[0] == 0 && !(s.status & IMU_ST_FUSION_OK), "NaN quaternion clears FUSION_OK");
    CHECK(s.gyro[0] == 32767 && s.gyro[1] == -32768 && (s.status & IMU_ST_SATURATED),
          "infinite rates saturate and set SATURATED");
    CHECK(imu_quantize(0.5f, 1.0f, -128, 127, &c) == 1 && imu_quantize(-0.5f, 1.0f, -128, 127, &c) == -1
              && imu_quantize(1.49f, 1.0f, -128, 127, &c) == 1 && c == 0,
          "round half away from zero");
}

int main(int argc, char **argv)
{
    const char *path = argc > 1 ? argv[1] : "vectors.json";
    FILE *fp = fopen(path, "rb");
    if (!fp) { fprintf(stderr, "cannot open %s\n", path); return 2; }
    size_t n = fread(text, 1, sizeof text - 1, fp);
    fclose(fp);
    text[n] = 0;
    jp = text;
    int root = jvalue();
    if (root < 0) { fprintf(stderr, "cannot parse %s near offset %ld\n", path, (long)(jp - text)); return 2; }
    test_crc(root);
    int vecs = jget(root, "vectors");
    CHECK(vecs >= 0 && J[vecs].n >= 8, "vectors.json holds the vectors");
    for (int i = 0; vecs >= 0 && i < J[vecs].n; i++) test_vector(jat(vecs, i));
    test_mixed_samples();
    test_node_state();
    test_quantize_edges();
    printf("%d vectors, %d passed, %d failed\n", vecs >= 0 ? J[vecs].n : 0, passed, failed);
    return failed ? 1 : 0;
}
