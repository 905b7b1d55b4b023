"""CRC-8/SAE-J1850 as used by the skin CAN protocol (spec: bytes 6 and 7).

Parameters: polynomial 0x1D, initial value 0xFF, no input or output reflection, final XOR 0xFF.
The check value (CRC of ASCII ``"123456789"``) is 0x4B.

A skin frame's CRC covers 10 bytes: the identifier's low byte, the identifier's high byte and
payload bytes 0..6; it is carried in payload byte 7.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "CRC8_CHECK",
    "CRC8_INIT",
    "CRC8_POLY",
    "CRC8_TABLE",
    "CRC8_XOROUT",
    "crc8",
    "crc8_update",
    "frame_crc",
    "id_prefix_register",
]

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF
CRC8_CHECK = 0x4B  # crc8(b"123456789")


def _make_table(poly: int) -> bytes:
    table = bytearray(256)
    for byte in range(256):
        reg = byte
        for _ in range(8):
            reg = ((reg << 1) ^ poly) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
        table[byte] = reg
    return bytes(table)


CRC8_TABLE: bytes = _make_table(CRC8_POLY)
"""Register update table: ``reg = CRC8_TABLE[reg ^ byte]`` processes one byte (MSB first)."""


def crc8_update(register: int, data: Iterable[int]) -> int:
    """Advance the raw CRC register over ``data`` (no initial value, no final XOR applied).

    Args:
        register: Current register value, 0..255.
        data: Bytes (or ints 0..255) to process in order.

    Returns:
        The new register value, 0..255.

    """
    table = CRC8_TABLE
    reg = register & 0xFF
    for byte in data:
        reg = table[reg ^ byte]
    return reg


def crc8(data: Iterable[int]) -> int:
    """CRC-8/SAE-J1850 of ``data`` (init 0xFF, final XOR 0xFF).

    Args:
        data: Bytes (or ints 0..255).

    Returns:
        The CRC, 0..255.

    """
    return crc8_update(CRC8_INIT, data) ^ CRC8_XOROUT


def id_prefix_register(arbitration_id: int) -> int:
    """Register value after the init value and the two identifier bytes (low, then high).

    The decoder precomputes this for all 2048 11-bit identifiers so that checking a frame only
    costs the 7 payload-byte table steps.

    Args:
        arbitration_id: 11-bit identifier, 0..0x7FF.

    Returns:
        The raw register (before payload bytes and final XOR), 0..255.

    """
    return crc8_update(CRC8_INIT, (arbitration_id & 0xFF, (arbitration_id >> 8) & 0xFF))


def frame_crc(arbitration_id: int, payload7: Iterable[int]) -> int:
    """CRC of a skin frame: over id low byte, id high byte and payload bytes 0..6.

    Args:
        arbitration_id: 11-bit identifier, 0..0x7FF.
        payload7: Payload bytes 0..6 (exactly 7 bytes are expected; not checked here).

    Returns:
        The value that belongs in payload byte 7, 0..255.

    """
    return crc8_update(id_prefix_register(arbitration_id), payload7) ^ CRC8_XOROUT
