# Host build and unit tests of the IMU node library: `make -C firmware_bridge/imu_node test`.
CC ?= gcc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -Werror -pedantic -ffp-contract=off
BUILD := build

.PHONY: test test-asan lib shared clean

test: $(BUILD)/test_imu_node
	./$(BUILD)/test_imu_node vectors.json

# the same tests under AddressSanitizer and UBSan
test-asan: imu_node.c imu_node.h test_imu_node.c
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -g -fsanitize=address,undefined -fno-sanitize-recover=all \
		-o $(BUILD)/test_imu_node_asan imu_node.c test_imu_node.c -lm
	./$(BUILD)/test_imu_node_asan vectors.json

lib: $(BUILD)/libimu_node.a

# for the emulator (ctypes): the same code the node runs
shared: $(BUILD)/libimu_node.so

$(BUILD)/libimu_node.so: imu_node.c imu_node.h
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -fPIC -shared -o $@ imu_node.c -lm

$(BUILD)/test_imu_node: imu_node.c imu_node.h test_imu_node.c
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -o $@ imu_node.c test_imu_node.c -lm

$(BUILD)/libimu_node.a: imu_node.c imu_node.h
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS) -c -o $(BUILD)/imu_node.o imu_node.c
	ar rcs $@ $(BUILD)/imu_node.o

clean:
	rm -rf $(BUILD)
