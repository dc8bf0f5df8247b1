/* rockwalk IMU node: packs IMU samples into CAN frames exactly as imu_node.dbc says.
 *
 * No heap, no stdio; fixed point as the BNO055 delivers it: quaternion Q14 (16384 = 1),
 * gyro 900 LSB = 1 rad/s, accel 100 LSB = 1 m/s^2, temperature 1 degC (int8).
 * One sample = 5 classic frames (IMU_TIME, IMU_GYRO, IMU_ACCEL, IMU_QUAT_WX, IMU_QUAT_YZ; ascending
 * IDs, so priority-ordered mailboxes keep the order) or one 32-byte CAN-FD frame. Classic frames:
 * byte 0 = SEQ, byte 7 = CRC-8/SAE-J1850 over (ID lo, ID hi, bytes 0..6); IMU_QUAT_YZ carries
 * GROUP_CRC16 (CRC-16/CCITT-FALSE over SEQ and the payload bytes of the sample).
 */
#ifndef ROCKWALK_IMU_NODE_H
#define ROCKWALK_IMU_NODE_H

#include <stddef.h>
#include <stdint.h>

#define IMU_PROTOCOL_VERSION 1
#define IMU_BASE_ID 0x100u
#define IMU_NODE_STRIDE 16u
#define IMU_MAX_NODES 16u
#define IMU_FRAMES_PER_SAMPLE 5u
#define IMU_FD_LEN 32u
#define IMU_BOOT_SAMPLES 16u

enum imu_msg { IMU_MSG_TIME = 0, IMU_MSG_GYRO = 1, IMU_MSG_ACCEL = 2, IMU_MSG_QUAT_WX = 3,
               IMU_MSG_QUAT_YZ = 4, IMU_MSG_FD = 8 };

/* status bits (IMU_TIME byte 5) */
#define IMU_ST_GYRO_OK 0x01u
#define IMU_ST_ACCEL_OK 0x02u
#define IMU_ST_FUSION_OK 0x04u
#define IMU_ST_SATURATED 0x08u
#define IMU_ST_BOOT 0x10u

/* LSB per SI unit */
#define IMU_LSB_QUAT 16384.0f
#define IMU_LSB_GYRO 900.0f
#define IMU_LSB_ACCEL 100.0f

/* errors of imu_unpack */
#define IMU_OK 0
#define IMU_E_ARG (-1)
#define IMU_E_ID (-2)
#define IMU_E_LEN (-3)
#define IMU_E_CRC (-4)
#define IMU_E_SEQ (-5)
#define IMU_E_GROUP (-6)

typedef struct {
    uint8_t seq;       /* sample counter mod 256 */
    uint32_t t_us;     /* node clock at the sample instant */
    int16_t quat[4];   /* w, x, y, z, Q14 */
    int16_t gyro[3];   /* 1/900 rad/s */
    int16_t accel[3];  /* 1/100 m/s^2 (specific force) */
    int8_t temp;       /* degC */
    uint8_t status;    /* IMU_ST_* */
    uint8_t calib;     /* BNO055 CALIB_STAT: sys<<6 | gyr<<4 | acc<<2 | mag */
} imu_sample_t;

typedef struct {
    uint16_t id;
    uint8_t len;
    uint8_t data[8];
} imu_frame_t;

typedef struct {
    uint16_t id;
    uint8_t len;
    uint8_t data[IMU_FD_LEN];
} imu_fd_frame_t;

typedef struct {
    uint8_t node_id;
    uint8_t seq;
    uint8_t boot_left;
} imu_node_t;

uint8_t imu_crc8_update(uint8_t crc, const uint8_t *p, size_t n);   /* start with 0xFF */
uint8_t imu_crc8(const uint8_t *p, size_t n);                       /* SAE-J1850 */
uint16_t imu_crc16_update(uint16_t crc, const uint8_t *p, size_t n); /* start with 0xFFFF */
uint16_t imu_crc16(const uint8_t *p, size_t n);                     /* CCITT-FALSE */

/* round_half_away(x * lsb) in single precision, saturated to [lo, hi]; *clipped |= 1 if it
 * saturated or x was NaN (NaN gives 0). */
int32_t imu_quantize(float x, float lsb, int32_t lo, int32_t hi, int *clipped);

/* Fill a sample from SI values: sets IMU_ST_SATURATED if gyro/accel clipped, clears
 * IMU_ST_FUSION_OK if the quaternion did not fit. */
void imu_sample_from_si(imu_sample_t *s, uint8_t seq, uint32_t t_us, const float quat[4],
                        const float gyro[3], const float accel[3], float temp_c, uint8_t status,
                        uint8_t calib);

uint16_t imu_frame_id(uint8_t node_id, enum imu_msg msg);
int imu_pack(const imu_sample_t *s, uint8_t node_id, imu_frame_t out[IMU_FRAMES_PER_SAMPLE]);
int imu_pack_fd(const imu_sample_t *s, uint8_t node_id, imu_fd_frame_t *out);
/* Check and join the 5 frames of one sample (any order); returns IMU_OK or IMU_E_*. */
int imu_unpack(const imu_frame_t in[IMU_FRAMES_PER_SAMPLE], imu_sample_t *s, uint8_t *node_id);
int imu_unpack_fd(const imu_fd_frame_t *in, imu_sample_t *s, uint8_t *node_id);

/* The node's sending state: sequence counter and the ST_BOOT flag after a reset. */
void imu_node_init(imu_node_t *n, uint8_t node_id);
int imu_node_pack(imu_node_t *n, imu_sample_t *s, imu_frame_t out[IMU_FRAMES_PER_SAMPLE]);

#endif
