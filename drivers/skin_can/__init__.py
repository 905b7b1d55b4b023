"""Skin CAN protocol v1: CRC, encoders, receive-side decoder, bus reader and log replay."""

from pathlib import Path

from drivers.skin_can.codec import (
    ACCEL_LSB,
    DIST_FAULT,
    DIST_FREE,
    DIST_MAX_MM,
    GYRO_LSB,
    MAX_BANKS,
    MAX_SENSORS_PER_UNIT,
    MAX_UNIT_ID,
    NOMINAL_PERIOD_S,
    STATE_FAULT,
    STATE_OK,
    STATE_STARTING,
    FrameType,
    UnitState,
    accel_message,
    encode_accel,
    encode_gyro,
    encode_prox,
    encode_status,
    gyro_message,
    make_id,
    make_message,
    prox_message,
    seal,
    split_id,
    status_message,
)
from drivers.skin_can.crc import crc8, frame_crc
from drivers.skin_can.decoder import STATE_NEVER, Counters, DropReason, SkinDecoder, UnitSpec
from drivers.skin_can.reader import BusReader
from drivers.skin_can.replay import ReplayResult, replay_log

DBC_PATH: Path = Path(__file__).with_name("skin.dbc")
"""The DBC description of the skin frames (for other CAN tools; unit 0's identifiers)."""

__all__ = [
    "ACCEL_LSB",
    "DBC_PATH",
    "DIST_FAULT",
    "DIST_FREE",
    "DIST_MAX_MM",
    "GYRO_LSB",
    "MAX_BANKS",
    "MAX_SENSORS_PER_UNIT",
    "MAX_UNIT_ID",
    "NOMINAL_PERIOD_S",
    "STATE_FAULT",
    "STATE_NEVER",
    "STATE_OK",
    "STATE_STARTING",
    "BusReader",
    "Counters",
    "DropReason",
    "FrameType",
    "ReplayResult",
    "SkinDecoder",
    "UnitSpec",
    "UnitState",
    "accel_message",
    "crc8",
    "encode_accel",
    "encode_gyro",
    "encode_prox",
    "encode_status",
    "frame_crc",
    "gyro_message",
    "make_id",
    "make_message",
    "prox_message",
    "replay_log",
    "seal",
    "split_id",
    "status_message",
]
