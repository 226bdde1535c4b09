"""The ctypes header must be byte-identical to the daemon's #[repr(C)] RadioFrameHeader."""

import ctypes

import pytest

from rascene import FrameFlags, RadioFrameHeader

# Field name -> byte offset, in declaration order, as fixed by the contract.
EXPECTED_OFFSETS = {
    "magic": 0,
    "version": 4,
    "sequence": 8,
    "hw_timestamp_ns": 16,
    "sys_timestamp_ns": 24,
    "flags": 32,
    "position_m": 40,
    "orientation_xyzw": 64,
    "dims": 96,
    "number_of_elements": 108,
    "range_start_m": 112,
    "range_step_m": 116,
    "azimuth_start_deg": 120,
    "azimuth_step_deg": 124,
    "elevation_start_deg": 128,
    "elevation_step_deg": 132,
    "noise_floor": 136,
    "peak": 140,
}


def test_size_and_alignment() -> None:
    assert ctypes.sizeof(RadioFrameHeader) == 144
    assert ctypes.alignment(RadioFrameHeader) == 8


def test_fields_are_declared_in_contract_order() -> None:
    assert [field[0] for field in RadioFrameHeader._fields_] == list(EXPECTED_OFFSETS)


@pytest.mark.parametrize(("field", "offset"), EXPECTED_OFFSETS.items())
def test_field_offset(field: str, offset: int) -> None:
    assert getattr(RadioFrameHeader, field).offset == offset


def test_type_name_matches_rust_side() -> None:
    assert RadioFrameHeader.type_name() == "rascene::RadioFrameHeader"


def test_flag_bits() -> None:
    assert [flag.name for flag in FrameFlags] == [
        "POSE_VALID",
        "CALIBRATED",
        "ADC_CLIPPED",
        "INCOMPLETE",
        "SIMULATED",
        "PAYLOAD",
        "RF_OFF",
        "CLOCK_UNSYNCHRONISED",
        "CLOCK_UNSETTLED",
    ]
    assert [int(flag) for flag in FrameFlags] == [1 << bit for bit in range(9)]


def test_a_frame_with_rf_off_or_incomplete_is_not_a_measurement() -> None:
    header = RadioFrameHeader()
    header.flags = int(FrameFlags.SIMULATED | FrameFlags.CALIBRATED)
    assert header.is_measurement
    for bit in (FrameFlags.RF_OFF, FrameFlags.INCOMPLETE):
        header.flags = int(FrameFlags.SIMULATED | bit)
        assert not header.is_measurement
