"""The IMU node's firmware-side library (C), its DBC and the shared test vectors."""
