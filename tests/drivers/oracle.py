"""An independent CRC for the tests: written from the spec, not from the driver's code."""

from __future__ import annotations


def bitwise_crc8(data: bytes) -> int:
    """Textbook MSB-first CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, xorout 0xFF."""
    reg = 0xFF
    for byte in data:
        reg ^= byte
        for _ in range(8):
            reg = ((reg << 1) ^ 0x1D) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
    return reg ^ 0xFF
