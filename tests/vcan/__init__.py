"""The vcan tier: tests on a real kernel SocketCAN stack (vcan0, vcan1), skipped without one."""
