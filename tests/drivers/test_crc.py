"""CRC-8/SAE-J1850 against an independent bitwise implementation."""

from hypothesis import given
from hypothesis import strategies as st

from drivers.skin_can.crc import (
    CRC8_CHECK,
    CRC8_TABLE,
    crc8,
    crc8_update,
    frame_crc,
    id_prefix_register,
)
from tests.drivers.oracle import bitwise_crc8


def test_check_value_of_123456789_is_0x4b() -> None:
    assert crc8(b"123456789") == 0x4B
    assert CRC8_CHECK == 0x4B
    assert bitwise_crc8(b"123456789") == 0x4B


def test_empty_input_is_init_xor_xorout() -> None:
    assert crc8(b"") == 0x00


def test_table_is_the_polynomial_0x1d() -> None:
    assert len(CRC8_TABLE) == 256
    assert CRC8_TABLE[0] == 0
    assert CRC8_TABLE[1] == 0x1D
    for byte in range(256):
        # one byte through a zero register == bitwise CRC with init 0 and no xorout
        reg = byte
        for _ in range(8):
            reg = ((reg << 1) ^ 0x1D) & 0xFF if reg & 0x80 else (reg << 1) & 0xFF
        assert CRC8_TABLE[byte] == reg


@given(st.binary(max_size=64))
def test_table_driven_equals_bitwise(data: bytes) -> None:
    assert crc8(data) == bitwise_crc8(data)


@given(st.integers(0, 0x7FF), st.binary(min_size=7, max_size=7))
def test_frame_crc_covers_id_low_id_high_then_payload(aid: int, payload: bytes) -> None:
    expected = bitwise_crc8(bytes((aid & 0xFF, aid >> 8)) + payload)
    assert frame_crc(aid, payload) == expected
    assert crc8_update(id_prefix_register(aid), payload) ^ 0xFF == expected


@given(st.binary(min_size=10, max_size=10), st.integers(0, 79))
def test_every_single_bit_error_in_the_10_crc_bytes_is_detected(data: bytes, bit: int) -> None:
    flipped = bytearray(data)
    flipped[bit // 8] ^= 1 << (bit % 8)
    assert crc8(flipped) != crc8(data)


def test_single_bit_errors_exhaustively_for_one_frame() -> None:
    # CRC-8 with a polynomial of more than one term detects all single-bit errors; also a
    # flip of the CRC byte itself changes it. Check every bit of a concrete 80-bit message.
    data = bytes(range(10))
    good = crc8(data)
    for bit in range(80):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        assert crc8(flipped) != good, bit
