"""`rascene.recording` (MCAP recordings of `rascene record`) and the voxel grid and points mirrors.

The first tests need no daemon: the dtype builder on hand-written schemas, the mirrors' layouts
as pinned by the Rust tests, and the reader on small MCAP files written here. The live tests
(skipped unless RASCENED_BIN is set, as in test_live_daemon.py) record a simulated daemon with
the real `rascene record` and read the file back.
"""

import ctypes
import itertools
import json
import math
import os
import signal
import struct
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from test_live_daemon import Daemon, open_subscriber, point_position_m

from rascene import (
    POSE_VALID,
    SIMULATED,
    Points,
    RadioFrameHeader,
    RecordingError,
    Scene,
    VoxelGrid,
    open_recording,
    radio_frame_cells,
    strongest_cell,
)
from rascene.cir import CirHeader
from rascene.scene import SceneHeader
from rascene.points import MAGIC as POINTS_MAGIC
from rascene.points import (
    POINT_DTYPE,
    POINT_FLAG_AZIMUTH_EDGE,
    POINT_FLAG_ELEVATION_EDGE,
    POINT_FLAG_RANGE_EDGE,
    Point,
    PointsHeader,
    point_array,
    points_service_name,
)
from rascene.points import VERSION as POINTS_VERSION
from rascene.recording import (
    CALIBRATION_MAGIC,
    MESSAGE_ENCODING,
    PROFILE,
    RAW_MAGIC,
    SCHEMA_ENCODING,
    SCHEMA_NAMES,
    Kind,
    decode,
    parse_schema,
    point_cloud_xyzi,
    radio_frame,
    raw_frame_parts,
    to_ctypes,
)
from rascene.status import (
    BOARD_CLOCK_SETTLED,
    RF_ON,
    SIMULATED as STATUS_SIMULATED,
    DaemonStatus,
    StatusSubscriber,
)
from rascene.voxel_grid import MAGIC as VOXEL_GRID_MAGIC
from rascene.voxel_grid import (
    VoxelGridHeader,
    voxel_centres_m,
    voxel_cube,
    voxel_grid_service_name,
)
from rascene.window import Window

# ---------------------------------------------------------------------------------------------
# The dtype builder, on a hand-written schema

HAND_WRITTEN_SCHEMA = """
{"header": {"type_name": "test::Header", "size": 48, "align": 8, "fields": [
    {"name": "magic", "offset": 0, "type": "u32", "count": 1},
    {"name": "kind", "offset": 4, "type": "u16", "count": 1},
    {"name": "level", "offset": 6, "type": "i16", "count": 1},
    {"name": "stamp_ns", "offset": 8, "type": "u64", "count": 1},
    {"name": "position_m", "offset": 16, "type": "f64", "count": 2},
    {"name": "dims", "offset": 32, "type": "u32", "count": 3},
    {"name": "gain", "offset": 44, "type": "f32", "count": 1}]},
 "payload": {"element": {"type_name": "test::Sample", "size": 12, "align": 4, "fields": [
    {"name": "re", "offset": 0, "type": "f32", "count": 1},
    {"name": "im", "offset": 4, "type": "f32", "count": 1},
    {"name": "tag", "offset": 8, "type": "i32", "count": 1}]}}}
"""


def hand_written_message(samples: int) -> bytes:
    header = struct.pack("<IHhQ2d3If", 0x52415343, 7, -3, 123_456_789_012, 1.5, -2.25, 4, 5, 6, 0.5)
    assert len(header) == 48
    return header + b"".join(struct.pack("<ffi", i, -i, 10 * i) for i in range(samples))


def field_of(dtype: np.dtype[Any], name: str) -> tuple[np.dtype[Any], int]:
    """(dtype, offset) of a structured dtype's field."""
    assert dtype.fields is not None, dtype
    field_dtype, offset, *_ = dtype.fields[name]
    return field_dtype, offset


def test_dtypes_are_built_from_the_schema() -> None:
    layout = parse_schema(HAND_WRITTEN_SCHEMA, topic="t/test")
    assert (layout.header_type, layout.element_type) == ("test::Header", "test::Sample")
    header = layout.header
    assert header.itemsize == 48
    assert header.names == ("magic", "kind", "level", "stamp_ns", "position_m", "dims", "gain")
    assert header.names is not None
    offsets = {name: field_of(header, name)[1] for name in header.names}
    assert offsets == {
        "magic": 0, "kind": 4, "level": 6, "stamp_ns": 8, "position_m": 16, "dims": 32, "gain": 44
    }  # fmt: skip
    assert field_of(header, "position_m")[0] == np.dtype(("<f8", (2,)))
    assert field_of(header, "dims")[0] == np.dtype(("<u4", (3,)))
    assert field_of(header, "level")[0] == np.dtype("<i2")
    assert layout.element.itemsize == 12
    assert [field_of(layout.element, n)[1] for n in ("re", "im", "tag")] == [0, 4, 8]

    decoded, payload = layout.split(hand_written_message(3), topic="t/test")
    assert isinstance(decoded, np.void)
    assert (int(decoded["magic"]), int(decoded["kind"]), int(decoded["level"])) == (
        0x52415343,
        7,
        -3,
    )
    assert int(decoded["stamp_ns"]) == 123_456_789_012
    assert decoded["position_m"].tolist() == [1.5, -2.25]
    assert decoded["dims"].tolist() == [4, 5, 6]
    assert float(decoded["gain"]) == 0.5
    assert payload.shape == (3,)
    assert payload["re"].tolist() == [0.0, 1.0, 2.0]
    assert payload["im"].tolist() == [0.0, -1.0, -2.0]
    assert payload["tag"].tolist() == [0, 10, 20]


def test_a_scalar_element_and_an_empty_payload() -> None:
    schema = json.loads(HAND_WRITTEN_SCHEMA)
    schema["payload"]["element"] = "i16"
    layout = parse_schema(schema, topic="t/test")
    assert layout.element == np.dtype("<i2")
    _, payload = layout.split(hand_written_message(0) + struct.pack("<3h", 1, -2, 3))
    assert payload.tolist() == [1, -2, 3]
    _, empty = layout.split(hand_written_message(0))
    assert empty.size == 0


@pytest.mark.parametrize("extra_bytes", [1, 6, 11, 13])
def test_a_message_that_is_not_header_and_whole_elements_is_refused(extra_bytes: int) -> None:
    layout = parse_schema(HAND_WRITTEN_SCHEMA, topic="t/test")
    message = hand_written_message(1) + bytes(extra_bytes)
    with pytest.raises(RecordingError) as error:
        layout.split(message, topic="t/test")
    text = str(error.value)
    assert text.startswith("t/test: ")
    assert f"a message of {48 + 12 + extra_bytes} bytes" in text
    assert "48-byte test::Header" in text and "whole 12-byte test::Sample elements" in text


def test_a_message_shorter_than_its_header_is_refused() -> None:
    layout = parse_schema(HAND_WRITTEN_SCHEMA, topic="t/test")
    with pytest.raises(RecordingError, match=r"^t/test: a message of 40 bytes is not a 48-byte"):
        layout.split(hand_written_message(0)[:40], topic="t/test")


def edited_schema(edit: Any) -> str:
    schema = json.loads(HAND_WRITTEN_SCHEMA)
    edit(schema)
    return json.dumps(schema)


def set_field(index: int, key: str, value: Any) -> Any:
    return lambda s: s["header"]["fields"][index].__setitem__(key, value)


@pytest.mark.parametrize(
    ("schema", "complaint"),
    [
        ("{not json", "the schema is not JSON"),
        ('{"payload": {"element": "f32"}}', "the schema has no header layout"),
        (edited_schema(lambda s: s.pop("payload")), "the schema has no payload element"),
        (edited_schema(set_field(1, "type", "f16")), "field kind has type 'f16'"),
        (edited_schema(set_field(2, "offset", 5)), "field level at byte 5 overlaps kind"),
        (edited_schema(set_field(6, "count", 2)), "field gain ends at byte 52, the struct has 48"),
        (edited_schema(set_field(0, "count", 0)), "the count of magic is 0"),
        (edited_schema(set_field(3, "name", "magic")), "field magic appears twice"),
        (edited_schema(lambda s: s["header"].pop("size")), "size is None"),
        (
            edited_schema(lambda s: s["payload"].__setitem__("element", "bool")),
            "payload element 'bool' is not one of",
        ),
    ],
)
def test_a_schema_it_cannot_read_is_refused(schema: str, complaint: str) -> None:
    with pytest.raises(RecordingError) as error:
        parse_schema(schema, topic="t/test")
    assert str(error.value).startswith("t/test"), error.value
    assert complaint in str(error.value)


# ---------------------------------------------------------------------------------------------
# The voxel grid and points mirrors (offsets as pinned by proto/src/voxel_grid.rs, points.rs)


def offsets_of(cls: type[ctypes.Structure]) -> dict[str, int]:
    return {name: getattr(cls, name).offset for name, *_ in cls._fields_}


def test_voxel_grid_header_layout() -> None:
    assert (ctypes.sizeof(VoxelGridHeader), ctypes.alignment(VoxelGridHeader)) == (128, 8)
    assert offsets_of(VoxelGridHeader) == {
        "magic": 0, "version": 4, "sequence": 8, "hw_timestamp_ns": 16, "sys_timestamp_ns": 24,
        "flags": 32, "position_m": 40, "orientation_xyzw": 64, "dims": 96,
        "number_of_elements": 108, "origin_m": 112, "voxel_m": 124,
    }  # fmt: skip
    for name in ("sequence", "hw_timestamp_ns", "sys_timestamp_ns", "flags", "orientation_xyzw"):
        assert getattr(VoxelGridHeader, name).offset == getattr(RadioFrameHeader, name).offset
    assert VoxelGridHeader.type_name() == "rascene::VoxelGridHeader"
    assert VOXEL_GRID_MAGIC.to_bytes(4, "big") == b"RASV"
    assert voxel_grid_service_name("p") == "p/voxel_grid"


def test_points_layouts() -> None:
    assert (ctypes.sizeof(Point), ctypes.alignment(Point)) == (32, 4)
    assert list(offsets_of(Point).values()) == [0, 4, 8, 12, 16, 20, 24, 28]
    assert (ctypes.sizeof(PointsHeader), ctypes.alignment(PointsHeader)) == (112, 8)
    assert offsets_of(PointsHeader) == {
        "magic": 0, "version": 4, "sequence": 8, "hw_timestamp_ns": 16, "sys_timestamp_ns": 24,
        "flags": 32, "position_m": 40, "orientation_xyzw": 64, "number_of_elements": 96,
        "detections": 100, "threshold_db": 104, "min_range_m": 108,
    }  # fmt: skip
    assert (Point.type_name(), PointsHeader.type_name()) == (
        "rascene::Point",
        "rascene::PointsHeader",
    )
    assert POINT_DTYPE.itemsize == 32
    assert POINT_DTYPE["flags"] == np.dtype("<u4")
    # As proto/src/points.rs POINT_FLAG_*.
    assert (POINT_FLAG_AZIMUTH_EDGE, POINT_FLAG_ELEVATION_EDGE, POINT_FLAG_RANGE_EDGE) == (1, 2, 4)
    assert POINT_DTYPE.names == tuple(offsets_of(Point))
    assert points_service_name("p") == "p/points"


def test_point_array_and_voxel_cube() -> None:
    edges = POINT_FLAG_AZIMUTH_EDGE | POINT_FLAG_RANGE_EDGE
    points = (Point * 2)(Point(1, 2, 3, 4, 5, 6, 7, 0), Point(-1, -2, -3, 40, 50, 60, 70, edges))
    header = PointsHeader(magic=POINTS_MAGIC, version=POINTS_VERSION, number_of_elements=2)
    array = point_array(header, points)
    assert array["x_m"].tolist() == [1.0, -1.0]
    assert array["elevation_deg"].tolist() == [7.0, 70.0]
    assert array["flags"].tolist() == [0, 0b101]
    assert point_array(header, bytes(points))["intensity"].tolist() == [4.0, 40.0]
    with pytest.raises(ValueError, match="payload of 1 points; the header says 2"):
        point_array(header, bytes(points)[:32])
    with pytest.raises(ValueError, match="not whole 32-byte points"):
        point_array(header, bytes(points)[:30])
    with pytest.raises(ValueError, match="version 1"):
        point_array(PointsHeader(magic=POINTS_MAGIC, version=1, number_of_elements=2), points)

    grid = VoxelGridHeader(magic=VOXEL_GRID_MAGIC, version=1, number_of_elements=24, voxel_m=0.5)
    grid.dims[:] = [2, 3, 4]
    grid.origin_m[:] = [-1.0, 0.0, -1.0]
    cube = voxel_cube(grid, np.arange(24, dtype=np.float32))
    assert cube.shape == (2, 3, 4) and cube[1, 2, 3] == (1 * 3 + 2) * 4 + 3
    x, y, z = voxel_centres_m(grid)
    assert x.tolist() == [-0.75, -0.25] and y.tolist() == [0.25, 0.75, 1.25]
    assert z.tolist() == [-0.75, -0.25, 0.25, 0.75]


# ---------------------------------------------------------------------------------------------
# The reader on MCAP files written here


def ctypes_layout(cls: type[ctypes.Structure]) -> dict[str, Any]:
    """The layout JSON of a ctypes mirror, as cli/src/recording/ writes it."""
    scalars: dict[Any, str] = {
        ctypes.c_uint8: "u8", ctypes.c_uint16: "u16", ctypes.c_uint32: "u32",
        ctypes.c_uint64: "u64", ctypes.c_int16: "i16", ctypes.c_int32: "i32",
        ctypes.c_int64: "i64", ctypes.c_float: "f32", ctypes.c_double: "f64",
    }  # fmt: skip
    fields = []
    for name, ctype, *_ in cls._fields_:
        scalar, count = (
            (ctype._type_, ctype._length_) if issubclass(ctype, ctypes.Array) else (ctype, 1)
        )
        fields.append(
            {
                "name": name,
                "offset": getattr(cls, name).offset,
                "type": scalars[scalar],
                "count": count,
            }
        )
    type_name = cls.type_name()  # type: ignore[operator]
    return {
        "type_name": type_name,
        "size": ctypes.sizeof(cls),
        "align": ctypes.alignment(cls),
        "fields": fields,
    }


# proto/src/raw.rs, written out by hand.
RAW_LAYOUT = {
    "type_name": "rascene::RawFrameHeader",
    "size": 136,
    "align": 8,
    "fields": [
        {"name": name, "offset": offset, "type": kind, "count": count}
        for name, offset, kind, count in [
            ("magic", 0, "u32", 1), ("version", 4, "u32", 1), ("sequence", 8, "u64", 1),
            ("hw_timestamp_ns", 16, "u64", 1), ("sys_timestamp_ns", 24, "u64", 1),
            ("flags", 32, "u64", 1), ("position_m", 40, "f64", 3),
            ("orientation_xyzw", 64, "f64", 4), ("number_of_elements", 96, "u32", 1),
            ("rx_bytes", 100, "u32", 1), ("symbols", 104, "u32", 1),
            ("samples_per_symbol", 108, "u32", 1), ("sent_symbols", 112, "u32", 1),
            ("valid_subcarriers", 116, "u32", 1), ("schedule", 120, "u32", 1),
            ("calibration_crc32", 124, "u32", 1), ("clipped_samples", 128, "u32", 1),
            ("reserved", 132, "u32", 1),
        ]
    ],
}  # fmt: skip


def small_radio_frame(sequence: int) -> bytes:
    header = RadioFrameHeader(magic=0x52415343, version=1, sequence=sequence, flags=SIMULATED)
    header.dims[:] = [4, 3, 5]
    header.number_of_elements = 60
    header.range_start_m, header.range_step_m = 0.5, 0.25
    header.azimuth_start_deg, header.azimuth_step_deg = -10.0, 5.0
    header.elevation_start_deg, header.elevation_step_deg = -5.0, 5.0
    header.noise_floor = 1.0
    cube = np.ones((4, 3, 5), dtype=np.float32)
    cube[0, 0, 0] = 1000.0  # nearer than min_range_m below
    cube[2, 1, 3] = 100.0 + sequence
    return bytes(header) + cube.tobytes()


def small_raw_frame() -> bytes:
    header = np.zeros(
        (), dtype=parse_schema({"header": RAW_LAYOUT, "payload": {"element": "u8"}}).header
    )
    rx = np.array([[1, -1], [2, -2], [3, -3], [4, -4], [5, -5], [6, -6]], dtype="<i2")
    sent = np.array([[1 + 2j, 3 - 4j]], dtype="<c8")
    for name, value in [
        ("magic", RAW_MAGIC), ("version", 1), ("sequence", 9), ("symbols", 2),
        ("samples_per_symbol", 3), ("rx_bytes", rx.nbytes), ("sent_symbols", 1),
        ("valid_subcarriers", 2), ("number_of_elements", rx.nbytes + sent.nbytes),
    ]:  # fmt: skip
        header[name] = value
    return header.tobytes() + rx.tobytes() + sent.tobytes()


def write_mcap(path: Path, channels: list[tuple[str, str, str, str, bytes, list[bytes]]]) -> None:
    """(topic, message encoding, schema name, schema encoding, schema data, messages) each."""
    writer_module = pytest.importorskip("mcap.writer")
    with open(path, "wb") as stream:
        writer = writer_module.Writer(stream)
        writer.start(profile=PROFILE, library="test_recording")
        for topic, message_encoding, name, encoding, data, messages in channels:
            schema_id = writer.register_schema(name, encoding, data)
            channel_id = writer.register_channel(topic, message_encoding, schema_id)
            for i, message in enumerate(messages):
                writer.add_message(channel_id, 1000 + 10 * i, message, 500 + 10 * i, i)
        writer.add_metadata("rascene.recording", {"prefix": "t", "frames": "2"})
        writer.finish()


def native(kind: Kind, header: dict[str, Any], element: Any, messages: list[bytes]) -> Any:
    schema = json.dumps({"header": header, "payload": {"element": element}}).encode()
    return (f"t/{kind}", MESSAGE_ENCODING, SCHEMA_NAMES[kind], SCHEMA_ENCODING, schema, messages)


@pytest.fixture
def written(tmp_path: Path) -> Path:
    path = tmp_path / "written.mcap"
    write_mcap(
        path,
        [
            native(
                Kind.RADIO_FRAME,
                ctypes_layout(RadioFrameHeader),
                "f32",
                [small_radio_frame(1), small_radio_frame(2)],
            ),
            native(Kind.RAW, RAW_LAYOUT, "u8", [small_raw_frame()]),
            ("t/other", "json", "other", "jsonschema", b"{}", [b"{}"]),
        ],
    )
    return path


def test_reads_channels_metadata_and_native_messages(written: Path) -> None:
    with open_recording(written) as recording:
        assert recording.profile == PROFILE
        assert recording.topics() == ["t/radio_frame", "t/raw", "t/other"]
        assert recording.metadata == {"prefix": "t", "frames": "2"}
        radio = recording.channels["t/radio_frame"]
        assert (radio.kind, radio.native, radio.message_count) == (Kind.RADIO_FRAME, True, 2)
        assert (recording.channels["t/other"].kind, recording.channels["t/other"].native) == (
            None,
            False,
        )

        messages = list(recording.messages())
        assert [(m.topic, m.log_time_ns, m.publish_time_ns) for m in messages] == [
            ("t/radio_frame", 1000, 500),
            ("t/raw", 1000, 500),
            ("t/radio_frame", 1010, 510),
        ]
        frames = [m for m in messages if m.kind == Kind.RADIO_FRAME]
        assert [int(m.header["sequence"]) for m in frames] == [1, 2]
        header, cube = radio_frame(frames[1])
        assert cube.shape == (4, 3, 5) and header.sequence == 2
        assert radio_frame_cells(frames[1].header, frames[1].payload)[2, 1, 3] == 102.0
        cell = strongest_cell(header, cube, min_range_m=0.6)
        assert (cell.range_m, cell.elevation_deg, cell.azimuth_deg, cell.value) == (
            1.0,
            0.0,
            5.0,
            102.0,
        )

        (raw,) = recording.messages(kinds=["raw"])
        parts = raw_frame_parts(raw.header, raw.payload)
        assert parts.rx_iq.shape == (6, 2) and parts.rx_iq[4].tolist() == [5, -5]
        assert parts.rx_complex()[1] == 2 - 2j
        assert parts.sent_x.shape == (1, 2) and parts.sent_x[0].tolist() == [1 + 2j, 3 - 4j]

        assert [m.topic for m in recording.messages(topics="t/radio_frame")] == [
            "t/radio_frame"
        ] * 2
        with pytest.raises(RecordingError, match="^t/other: message encoding 'json' is not"):
            recording.messages(topics=["t/other"])
        with pytest.raises(RecordingError, match="^t/nothing: no such channel"):
            recording.messages(topics=["t/nothing"])


def test_a_channel_with_an_unknown_schema_encoding_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "unknown.mcap"
    layout = json.dumps({"header": ctypes_layout(RadioFrameHeader), "payload": {"element": "f32"}})
    write_mcap(
        path,
        [
            native(Kind.RAW, RAW_LAYOUT, "u8", [small_raw_frame()]),
            ("t/radio_frame", MESSAGE_ENCODING, "rascene.RadioFrame", "rascene.layout+yaml",
             layout.encode(), [small_radio_frame(1)]),
        ],
    )  # fmt: skip
    with open_recording(path) as recording:
        assert len(list(recording.messages(kinds=[Kind.RAW]))) == 1
        selections: list[dict[str, Any]] = [
            {},
            {"topics": "t/radio_frame"},
            {"kinds": ["radio_frame"]},
        ]
        for select in selections:
            with pytest.raises(RecordingError) as error:
                recording.messages(**select)
            assert str(error.value) == (
                "t/radio_frame: unknown schema encoding 'rascene.layout+yaml' of schema "
                "'rascene.RadioFrame' (this reader knows 'rascene.layout+json')"
            )


def test_a_message_of_the_wrong_size_is_refused_while_reading(tmp_path: Path) -> None:
    path = tmp_path / "short.mcap"
    frames = [small_radio_frame(1), small_radio_frame(2)[:-2]]
    write_mcap(path, [native(Kind.RADIO_FRAME, ctypes_layout(RadioFrameHeader), "f32", frames)])
    with open_recording(path) as recording:
        messages = recording.messages()
        assert int(next(messages).header["sequence"]) == 1
        with pytest.raises(RecordingError) as error:
            next(messages)
        assert str(error.value) == (
            "t/radio_frame: a message of 382 bytes is not a 144-byte rascene::RadioFrameHeader "
            "followed by whole 4-byte f32 elements"
        )


def test_a_file_without_summary_is_read_linearly(tmp_path: Path) -> None:
    writer_module = pytest.importorskip("mcap.writer")
    path = tmp_path / "no-summary.mcap"
    with open(path, "wb") as stream:
        writer = writer_module.Writer(
            stream,
            index_types=writer_module.IndexType.NONE,
            repeat_channels=False,
            repeat_schemas=False,
            use_chunking=False,
            use_statistics=False,
            use_summary_offsets=False,
        )
        writer.start(profile=PROFILE)
        schema = json.dumps({"header": RAW_LAYOUT, "payload": {"element": "u8"}}).encode()
        schema_id = writer.register_schema(SCHEMA_NAMES[Kind.RAW], SCHEMA_ENCODING, schema)
        channel_id = writer.register_channel("t/raw", MESSAGE_ENCODING, schema_id)
        writer.add_message(channel_id, 7, small_raw_frame(), 6)
        writer.finish()
    with open_recording(path) as recording:
        assert recording.channels["t/raw"].kind == Kind.RAW
        assert recording.channels["t/raw"].message_count is None
        (message,) = recording.messages()
        assert (message.log_time_ns, int(message.header["sequence"])) == (7, 9)


def test_a_file_cut_short_is_refused_with_the_way_to_recover_it(written: Path) -> None:
    data = written.read_bytes()
    cut = written.with_name("cut.mcap")
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(RecordingError, match=r"not finished .*rascene recover"):
        open_recording(cut)


def test_a_flipped_byte_in_a_chunk_is_refused_not_read(written: Path) -> None:
    from mcap.reader import make_reader

    with open(written, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and summary.chunk_indexes
    chunk = summary.chunk_indexes[0]
    data = bytearray(written.read_bytes())
    # In the chunk's records, past its header.
    data[chunk.chunk_start_offset + chunk.chunk_length - 20] ^= 0x10
    flipped = written.with_name("flipped.mcap")
    flipped.write_bytes(bytes(data))
    with open_recording(flipped) as recording, pytest.raises(RecordingError, match="damaged"):
        list(recording.messages())


def test_to_ctypes_names_the_missing_fields() -> None:
    layout = parse_schema({"header": RAW_LAYOUT, "payload": {"element": "u8"}})
    header = np.zeros(1, dtype=layout.header)[0]
    with pytest.raises(ValueError, match="the header has no field dims, range_start_m"):
        to_ctypes(header, RadioFrameHeader)


# ---------------------------------------------------------------------------------------------
# Live: the real daemon and the real recorder

DAEMON_BIN = os.environ.get("RASCENED_BIN")
live = pytest.mark.skipif(
    not DAEMON_BIN, reason="RASCENED_BIN is not set (path of a built rascened binary)"
)

RECORDED_FRAMES = 10
TARGET_RANGE_M = 3.0
TARGET_AZIMUTH_DEG = 20.0
TARGET_ELEVATION_DEG = 0.0
TARGET_RCS_DBSM = 10.0
MIN_RANGE_M = 1.0
CLOUD_TOLERANCE_M = 0.25
CLOUD_MIN_INTENSITY_DB = 20.0
RECORD_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 20.0
STATUS_WAIT_S = 1.5
# Keyframe windows every 0.5 s: the recorded second holds one to three.
DAEMON_CONFIG = (
    "[payload]\nenabled = false\n[outputs.raw]\nenabled = true\n[outputs.window]\nperiod_s = 0.5\n"
)


class RecordedDaemon(Daemon):
    """test_live_daemon's `Daemon` with a configuration, running until it is interrupted."""

    def __init__(self, scene: Path, config: Path, prefix: str, log_dir: Path) -> None:
        assert DAEMON_BIN is not None
        if not Path(DAEMON_BIN).is_file():
            pytest.fail(f"RASCENED_BIN={DAEMON_BIN!r} is not a file")
        self._stderr_path = log_dir / "rascened.stderr"
        with (
            open(log_dir / "rascened.stdout", "wb") as stdout,
            open(self._stderr_path, "wb") as stderr,
        ):
            self.process = subprocess.Popen(
                [DAEMON_BIN, "--sim", "--scene", str(scene), "--config", str(config),
                 "--service-prefix", prefix],
                stdin=subprocess.DEVNULL,
                stdout=stdout,
                stderr=stderr,
            )  # fmt: skip

    def interrupt(self) -> None:
        """SIGINT, as Ctrl-C; kills it if it does not stop in time."""
        if self.has_exited():
            return
        self.process.send_signal(signal.SIGINT)
        try:
            self.process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.stop()
            self.fail(f"rascened did not stop within {STOP_TIMEOUT_S} s of SIGINT")


@dataclass(frozen=True)
class LiveRecording:
    prefix: str
    # `rascene record --raw --frames 10`.
    path: Path
    # `<prefix>/status` while the daemon ran, through `rascene.StatusSubscriber`.
    status: DaemonStatus


def record(daemon: Daemon, prefix: str, output: Path, *args: str) -> None:
    assert DAEMON_BIN is not None
    recorder = Path(DAEMON_BIN).with_name("rascene")
    if not recorder.is_file():
        pytest.fail(f"no rascene CLI next to RASCENED_BIN: {recorder}")
    command = [str(recorder), "--prefix", prefix, "record", *args, "-o", str(output)]
    try:
        done = subprocess.run(
            command, capture_output=True, text=True, timeout=RECORD_TIMEOUT_S, check=False
        )
    except subprocess.TimeoutExpired:
        daemon.fail(f"{' '.join(command)} did not finish within {RECORD_TIMEOUT_S} s")
    if done.returncode != 0:
        daemon.fail(f"{' '.join(command)} exited {done.returncode}: {done.stderr}{done.stdout}")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveRecording]:
    directory = tmp_path_factory.mktemp("recording")
    prefix = f"rascene-rec-{os.getpid()}-{uuid.uuid4().hex[:12]}"
    x, y, z = point_position_m(TARGET_RANGE_M, TARGET_AZIMUTH_DEG, TARGET_ELEVATION_DEG)
    scene = directory / "scene.toml"
    scene.write_text(
        f"[[point]]\nposition_m = [{x!r}, {y!r}, {z!r}]\nrcs_dbsm = {TARGET_RCS_DBSM}\n"
    )
    config = directory / "rascened.toml"
    config.write_text(DAEMON_CONFIG)
    live_recording = LiveRecording(prefix, directory / "run.mcap", DaemonStatus())
    daemon = RecordedDaemon(scene, config, prefix, directory)
    try:
        with open_subscriber(daemon, prefix) as subscriber:
            # Once a frame is out, every output service exists; a little later the first
            # status is out too (once a second, history 1), so the recording gets one.
            first_frame_at = None
            for _ in subscriber.frames(timeout_s=30.0):
                first_frame_at = first_frame_at or time.monotonic()
                if time.monotonic() - first_frame_at >= STATUS_WAIT_S:
                    break
        with StatusSubscriber(prefix) as status_subscriber:
            # The first one is the last published (history 1), up to a second old: wait for
            # one that counts a full second of frames.
            figures = status_subscriber.latest(timeout_s=3.0)
            deadline = time.monotonic() + 5.0
            while figures.frames_published < 10 and time.monotonic() < deadline:
                figures = status_subscriber.latest(timeout_s=3.0)
            live_recording = LiveRecording(prefix, live_recording.path, figures)
        record(daemon, prefix, live_recording.path, "--raw", "--frames", str(RECORDED_FRAMES))
        daemon.interrupt()
        if daemon.process.returncode != 0:
            daemon.fail("rascened did not exit cleanly on SIGINT")
    finally:
        daemon.stop()
    yield live_recording


def expected_target_m() -> npt.NDArray[np.float64]:
    azimuth = math.radians(TARGET_AZIMUTH_DEG)
    return np.array([TARGET_RANGE_M * math.sin(azimuth), TARGET_RANGE_M * math.cos(azimuth), 0.0])


NATIVE_KINDS = [
    Kind.RADIO_FRAME,
    Kind.VOXEL_GRID,
    Kind.POINTS,
    Kind.WINDOW,
    Kind.SCENE,
    Kind.STATUS,
    Kind.RAW,
    Kind.CALIBRATION,
    Kind.CONFIG,
]


@live
def test_live_topics_schemas_and_metadata(recorded: LiveRecording) -> None:
    from mcap.reader import make_reader

    p = recorded.prefix
    with open(recorded.path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "rascene"
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        channels = {channel.topic: channel for channel in summary.channels.values()}
        expected = {f"{p}/{kind}" for kind in NATIVE_KINDS} | {
            f"{p}/foxglove/cells",
            f"{p}/foxglove/pose",
        }
        assert set(channels) - {f"{p}/cir"} == expected
        for kind in Kind:
            channel = channels.get(f"{p}/{kind}")
            if channel is None:
                continue
            schema = summary.schemas[channel.schema_id]
            assert (channel.message_encoding, schema.encoding, schema.name) == (
                "rascene.repr-c",
                "rascene.layout+json",
                SCHEMA_NAMES[kind],
            )
            assert json.loads(schema.data)["header"]["type_name"] == channel.metadata["header_type"]
        for suffix, name in [("cells", "foxglove.PointCloud"), ("pose", "foxglove.FrameTransform")]:
            channel = channels[f"{p}/foxglove/{suffix}"]
            schema = summary.schemas[channel.schema_id]
            assert (channel.message_encoding, schema.encoding, schema.name) == (
                "protobuf",
                "protobuf",
                name,
            )
        counts = summary.statistics.channel_message_counts
        assert counts[channels[f"{p}/radio_frame"].id] == RECORDED_FRAMES
        assert counts[channels[f"{p}/foxglove/cells"].id] == RECORDED_FRAMES
        assert counts[channels[f"{p}/calibration"].id] == 1
        (metadata,) = [m for m in reader.iter_metadata() if m.name == "rascene.recording"]
        assert metadata.metadata["frames"] == str(RECORDED_FRAMES)
        assert metadata.metadata["frames_lost"] == "0"
        assert (metadata.metadata["prefix"], metadata.metadata["raw"]) == (p, "true")
        assert metadata.metadata["recorder"].startswith("rascene ")
        assert int(metadata.metadata["started_unix_ns"]) <= summary.statistics.message_start_time


def assert_same_layout(dtype: np.dtype[Any], cls: type[ctypes.Structure]) -> None:
    assert dtype.itemsize == ctypes.sizeof(cls), cls.__name__
    assert dtype.names == tuple(name for name, *_ in cls._fields_), cls.__name__
    for name, *_ in cls._fields_:
        field_dtype, offset = field_of(dtype, name)
        ctypes_field = getattr(cls, name)
        assert (offset, field_dtype.itemsize) == (ctypes_field.offset, ctypes_field.size), (
            f"{cls.__name__}.{name}"
        )


@live
def test_live_schemas_match_the_ctypes_mirrors(recorded: LiveRecording) -> None:
    mirrors: dict[Kind, type[ctypes.Structure]] = {
        Kind.RADIO_FRAME: RadioFrameHeader,
        Kind.VOXEL_GRID: VoxelGridHeader,
        Kind.POINTS: PointsHeader,
        Kind.CIR: CirHeader,
        Kind.SCENE: SceneHeader,
        Kind.STATUS: DaemonStatus,
    }
    with open_recording(recorded.path) as recording:
        compared = []
        for kind, cls in mirrors.items():
            topic = f"{recorded.prefix}/{kind}"
            if topic not in recording.channels:
                assert kind == Kind.CIR, f"{topic} was not recorded"
                continue
            layout = recording.layout(topic)
            assert layout.header_type == cls.type_name()  # type: ignore[operator]
            assert_same_layout(layout.header, cls)
            compared.append(kind)
        assert set(compared) >= {
            Kind.RADIO_FRAME,
            Kind.VOXEL_GRID,
            Kind.POINTS,
            Kind.SCENE,
            Kind.STATUS,
        }
        points = recording.layout(f"{recorded.prefix}/points")
        assert points.element_type == "rascene::Point"
        assert_same_layout(points.element, Point)
        assert points.element == POINT_DTYPE
        assert recording.layout(f"{recorded.prefix}/radio_frame").element == np.dtype("<f4")
        raw = recording.layout(f"{recorded.prefix}/raw")
        assert (
            raw.header == parse_schema({"header": RAW_LAYOUT, "payload": {"element": "u8"}}).header
        )
        calibration = recording.layout(f"{recorded.prefix}/calibration").header
        assert calibration.itemsize == 40
        assert calibration.names is not None
        assert [field_of(calibration, n)[1] for n in calibration.names] == [0, 4, 8, 16, 24, 32, 36]


@live
def test_live_radio_frames_show_the_target(recorded: LiveRecording) -> None:
    with open_recording(recorded.path) as recording:
        frames = [radio_frame(m) for m in recording.messages(kinds=[Kind.RADIO_FRAME])]
        assert len(frames) == RECORDED_FRAMES
        sequences = [header.sequence for header, _ in frames]
        assert sequences == list(range(sequences[0], sequences[0] + RECORDED_FRAMES))
        misplaced = []
        for header, cube in frames:
            assert header.flags & SIMULATED
            cell = strongest_cell(header, cube, min_range_m=MIN_RANGE_M)
            if not (
                abs(cell.range_m - TARGET_RANGE_M) <= header.range_step_m
                and abs(cell.azimuth_deg - TARGET_AZIMUTH_DEG) <= header.azimuth_step_deg
            ):
                misplaced.append((header.sequence, cell))
        assert not misplaced, (
            f"strongest cell beyond {MIN_RANGE_M} m not at the target: {misplaced}"
        )

        # The per-frame outputs are of the recorded frames, consecutive too.
        for kind in (Kind.VOXEL_GRID, Kind.POINTS):
            of_kind = [int(m.header["sequence"]) for m in recording.messages(kinds=[kind])]
            assert len(of_kind) >= RECORDED_FRAMES - 2, (kind, of_kind)
            assert of_kind == list(range(of_kind[0], of_kind[0] + len(of_kind))), (kind, of_kind)
            assert set(of_kind) <= set(sequences), (kind, of_kind, sequences)


@live
def test_live_recorded_outputs_decode_as_the_live_subscribers_yield_them(
    recorded: LiveRecording,
) -> None:
    target = expected_target_m()
    with open_recording(recorded.path) as recording:
        grids = list(recording.frames("voxel_grid"))
        clouds = list(recording.frames(Kind.POINTS))
        frames = list(recording.frames(Kind.RADIO_FRAME))
        assert len(grids) >= RECORDED_FRAMES - 2 and len(clouds) >= RECORDED_FRAMES - 2
        assert [f.header.sequence for f in frames] == [
            int(m.header["sequence"]) for m in recording.messages(kinds=[Kind.RADIO_FRAME])
        ]
        for grid in grids:
            assert isinstance(grid, VoxelGrid) and grid.data.shape == (64, 64, 32)
            axes = grid.axes()
            # Beyond the Tx->Rx leakage at the array.
            x, y, z = np.meshgrid(axes["x_m"], axes["y_m"], axes["z_m"], indexing="ij")
            beyond = np.where(np.sqrt(x**2 + y**2 + z**2) >= MIN_RANGE_M, grid.data, 0.0)
            ix, iy, iz = np.unravel_index(int(np.argmax(beyond)), grid.data.shape)
            peak = np.array([axes["x_m"][ix], axes["y_m"][iy], axes["z_m"][iz]])
            assert np.all(np.abs(peak - target) <= CLOUD_TOLERANCE_M), (peak, target)
        for cloud in clouds:
            assert isinstance(cloud, Points)
            beyond = cloud.xyz_m()[cloud.points["range_m"] >= MIN_RANGE_M]
            assert len(beyond) and np.min(np.linalg.norm(beyond - target, axis=1)) <= 0.25
        # Keyframes every 0.5 s of board time; each keyframe is its frame's voxel grid.
        windows = list(recording.frames(Kind.WINDOW))
        assert 1 <= len(windows) <= 3, len(windows)
        grids_by_sequence = {g.header.sequence: g for g in grids}
        for window in windows:
            assert isinstance(window, Window) and window.data.shape[1:] == (64, 64, 32)
            assert window.data.shape[0] == window.header.frames
            reference = window.header.slots[window.header.frames - 1].sequence
            assert window.header.sequence == reference
            if reference in grids_by_sequence:
                assert np.array_equal(window.data[-1], grids_by_sequence[reference].data)
        # A scene per window (the last one's may come after the recorder stopped), each in its
        # window's reference frame, the target occupied where the strongest voxel is.
        scenes = list(recording.frames(Kind.SCENE))
        assert len(scenes) >= len(windows) - 1
        windows_by_sequence = {w.header.sequence: w for w in windows}
        for scene in scenes:
            assert isinstance(scene, Scene) and scene.occupied.shape == (64, 64, 32)
            assert scene.header.sequence in windows_by_sequence
            assert scene.header.frames == windows_by_sequence[scene.header.sequence].header.frames
            x, y, z = scene.voxel_centres()
            ix, iy, iz = np.unravel_index(int(np.argmax(scene.level_db)), scene.level_db.shape)
            peak = np.array([x[ix], y[iy], z[iz]])
            assert np.all(np.abs(peak - target) <= CLOUD_TOLERANCE_M), (peak, target)
            assert scene.occupied[ix, iy, iz]
        (status,) = itertools.islice(recording.messages(kinds=[Kind.STATUS]), 1)
        with pytest.raises(ValueError, match="no typed sample for kind status"):
            decode(status)
        with pytest.raises(ValueError, match="no typed samples for kind raw"):
            recording.frames(Kind.RAW)


@live
def test_live_raw_frames_and_calibration(recorded: LiveRecording) -> None:
    with open_recording(recorded.path) as recording:
        radio_sequences = {
            int(m.header["sequence"]) for m in recording.messages(kinds=[Kind.RADIO_FRAME])
        }
        raws = list(recording.messages(kinds=[Kind.RAW]))
        assert len(raws) >= RECORDED_FRAMES - 2
        for message in raws:
            h = message.header
            symbols, per_symbol = int(h["symbols"]), int(h["samples_per_symbol"])
            rx_bytes, sent, subcarriers = (
                int(h["rx_bytes"]),
                int(h["sent_symbols"]),
                int(h["valid_subcarriers"]),
            )
            assert (int(h["magic"]), int(h["version"])) == (RAW_MAGIC, 1)
            assert rx_bytes == symbols * per_symbol * 4 > 0
            # The X of every symbol, the fill pattern's too.
            assert sent == symbols
            assert message.payload.dtype == np.uint8
            assert (
                message.payload.size
                == int(h["number_of_elements"])
                == rx_bytes + 8 * sent * subcarriers
            )
            assert int(h["calibration_crc32"]) == 0
            assert int(h["sequence"]) in radio_sequences
            parts = raw_frame_parts(h, message.payload)
            assert parts.rx_iq.shape == (symbols * per_symbol, 2)
            assert parts.sent_x.shape == (sent, subcarriers)
            assert np.count_nonzero(parts.rx_iq) > parts.rx_iq.size // 2

        (calibration,) = recording.messages(kinds=[Kind.CALIBRATION])
        assert (int(calibration.header["magic"]), int(calibration.header["version"])) == (
            CALIBRATION_MAGIC,
            1,
        )
        assert int(calibration.header["number_of_elements"]) == 0
        assert int(calibration.header["crc32"]) == 0
        assert calibration.payload.size == 0

        # Once a second, so there is usually one (the fixture waits for it), but not always.
        for status in recording.messages(kinds=[Kind.STATUS]):
            assert status.payload.size == 0
            assert to_ctypes(status.header, DaemonStatus).magic == 0x52535441


def decoded_clouds(path: Path, prefix: str) -> list[tuple[int, Any]]:
    """(publish time, foxglove.PointCloud) of every cells message, with the official reader."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        return [
            (message.publish_time, cloud)
            for _, _, message, cloud in reader.iter_decoded_messages(
                topics=[f"{prefix}/foxglove/cells"]
            )
        ]


@live
def test_live_foxglove_cloud_strongest_point_is_the_target(recorded: LiveRecording) -> None:
    clouds = decoded_clouds(recorded.path, recorded.prefix)
    assert len(clouds) == RECORDED_FRAMES
    for _, cloud in clouds:
        points = point_cloud_xyzi(cloud)
        strongest = points[np.argmax(points[:, 3])]
        assert np.linalg.norm(strongest[:3] - expected_target_m()) <= CLOUD_TOLERANCE_M, strongest
        assert strongest[3] > CLOUD_MIN_INTENSITY_DB


@live
def test_live_foxglove_cloud_beyond_the_leakage_shows_the_target(recorded: LiveRecording) -> None:
    clouds = decoded_clouds(recorded.path, recorded.prefix)
    assert len(clouds) == RECORDED_FRAMES
    with open_recording(recorded.path) as recording:
        frames = {
            m.publish_time_ns: radio_frame(m) for m in recording.messages(kinds=["radio_frame"])
        }
        poses = list(recording.foxglove_messages(f"{recorded.prefix}/foxglove/pose"))
    for publish_time, cloud in clouds:
        assert cloud.frame_id == "rascene_sensor"
        points = point_cloud_xyzi(cloud)
        far = points[np.linalg.norm(points[:, :3], axis=1) >= MIN_RANGE_M]
        assert len(far) > 0
        strongest = far[np.argmax(far[:, 3])]
        distance = float(np.linalg.norm(strongest[:3] - expected_target_m()))
        assert distance <= CLOUD_TOLERANCE_M, (strongest, distance)
        assert strongest[3] > CLOUD_MIN_INTENSITY_DB, strongest
        # The intensity is the radio frame's strongest cell there, in dB over its noise floor.
        header, cube = frames[publish_time]
        cell = strongest_cell(header, cube, min_range_m=MIN_RANGE_M)
        assert strongest[3] == pytest.approx(
            20 * math.log10(cell.value / header.noise_floor), abs=0.01
        )
    # The pose channel has one transform per frame whose pose is valid.
    valid = sum(1 for header, _ in frames.values() if header.flags & POSE_VALID)
    assert len(poses) == valid
    for pose in poses:
        assert (pose.message.parent_frame_id, pose.message.child_frame_id) == (
            "world",
            "rascene_sensor",
        )


@live
def test_live_example_saves_the_recorded_frames_to_numpy(
    recorded: LiveRecording, tmp_path: Path
) -> None:
    example = Path(__file__).resolve().parents[1] / "examples" / "recording_to_numpy.py"
    output = tmp_path / "frames.npz"
    env = {**os.environ, "PYTHONPATH": str(example.parents[1])}
    done = subprocess.run(
        [sys.executable, str(example), str(recorded.path), "--output", str(output)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert f"{RECORDED_FRAMES} frames of" in done.stdout, done.stdout
    with np.load(output) as saved:
        frames = saved["frames"]
        assert frames.shape[0] == RECORDED_FRAMES and frames.ndim == 4
        assert np.all(np.diff(saved["sequence"].astype(np.int64)) == 1)
        ranges, azimuths = saved["range_m"], saved["azimuth_deg"]
        beyond = ranges >= MIN_RANGE_M
        for cube in frames:
            r, _, a = np.unravel_index(np.argmax(cube[beyond]), cube[beyond].shape)
            assert abs(ranges[beyond][r] - TARGET_RANGE_M) <= ranges[1] - ranges[0]
            assert abs(azimuths[a] - TARGET_AZIMUTH_DEG) <= azimuths[1] - azimuths[0]


@live
def test_live_status_subscriber_reads_the_daemons_figures(recorded: LiveRecording) -> None:
    status = recorded.status
    assert (status.magic, status.version) == (0x52535441, 3)
    assert abs(status.frames_per_s - 10.0) < 1.0, status.frames_per_s
    # The board clock mapping settles within the first second, without a step.
    assert status.flags & BOARD_CLOCK_SETTLED and status.board_clock_steps == 0
    assert 0.0 <= status.board_clock_jitter_us < 1000.0, status.board_clock_jitter_us
    assert status.frames_published >= 10
    assert status.flags & (RF_ON | STATUS_SIMULATED) == RF_ON | STATUS_SIMULATED
    assert 40.0 < status.temperature_c < 60.0


@live
def test_live_recorded_configuration_is_the_daemons_processing_sections(
    recorded: LiveRecording,
) -> None:
    import tomllib

    with open_recording(recorded.path) as recording:
        (message,) = list(recording.messages(kinds=["config"]))
    text = bytes(message.payload).decode()
    assert message.header["number_of_elements"] == len(text.encode())
    sections = tomllib.loads(text)
    assert {"numerology", "sensing", "grid", "outputs"} <= set(sections)
    assert "payload" not in sections  # only what the pipeline and its outputs are built from
    assert sections["outputs"]["raw"]["enabled"] is True
