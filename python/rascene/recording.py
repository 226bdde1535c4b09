"""Reading the MCAP recordings of `rascene record` (`cli/src/recording/`).

A recording holds, per daemon service `<prefix>/<kind>`, a "native" channel: message encoding
`rascene.repr-c` (the sample's `#[repr(C)]` user header, little-endian, immediately followed by
its payload elements) and schema encoding `rascene.layout+json`, a JSON description of both:

    {"header": {"type_name": "rascene::RadioFrameHeader", "size": 144, "align": 8,
                "fields": [{"name": "magic", "offset": 0, "type": "u32", "count": 1}, ...]},
     "payload": {"element": "f32"}}

The element is a scalar type name or a struct layout like "header". This module builds the
numpy dtypes from that JSON alone (a field with count > 1 becomes a subarray), so it reads a
recording without the ctypes mirrors of this package; `to_ctypes` converts a header to a
mirror by field name where one is wanted (e.g. for the `rascene.radio_frame` helpers).

Two more channels, for Foxglove: `<prefix>/foxglove/cells` (`foxglove.PointCloud`) and
`<prefix>/foxglove/pose` (`foxglove.FrameTransform`), protobuf; see `foxglove_messages`.

Needs the `mcap` package (and `mcap-protobuf-support` for the Foxglove channels):
`pip install 'rascene[recording]'`. The dtype builder (`parse_schema`) needs only numpy.
"""

import ctypes
import enum
import itertools
import json
import os
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any, NamedTuple, Self, TypeVar

import numpy as np
import numpy.typing as npt

from . import cir, points, scene, voxel_grid, window
from .radio_frame import RadioFrame, RadioFrameHeader, validate_header

if TYPE_CHECKING:
    from mcap.reader import McapReader
    from mcap.records import Channel as McapChannel
    from mcap.records import Schema as McapSchema

MESSAGE_ENCODING = "rascene.repr-c"
SCHEMA_ENCODING = "rascene.layout+json"
PROFILE = "rascene"
METADATA_NAME = "rascene.recording"
SENSOR_FRAME_ID = "rascene_sensor"
WORLD_FRAME_ID = "world"
# Topic suffixes of the Foxglove channels (`<prefix>/<suffix>`).
CELLS_TOPIC = "foxglove/cells"
POSE_TOPIC = "foxglove/pose"

RAW_MAGIC = 0x52415352  # ASCII "RASR" as a big-endian u32
CALIBRATION_MAGIC = 0x5253434C  # ASCII "RSCL"
CONFIG_MAGIC = 0x52534346  # ASCII "RSCF"

_INSTALL_HINT = "pip install 'rascene[recording]'"
_MCAP_MAGIC = b"\x89MCAP0\r\n"


class Kind(enum.StrEnum):
    """A natively recorded service; the value is its name suffix, which is also the topic's."""

    RADIO_FRAME = "radio_frame"
    VOXEL_GRID = "voxel_grid"
    POINTS = "points"
    CIR = "cir"
    WINDOW = "window"
    SCENE = "scene"
    STATUS = "status"
    RAW = "raw"
    CALIBRATION = "calibration"
    CONFIG = "config"


SCHEMA_NAMES: dict[Kind, str] = {
    Kind.RADIO_FRAME: "rascene.RadioFrame",
    Kind.VOXEL_GRID: "rascene.VoxelGrid",
    Kind.POINTS: "rascene.Points",
    Kind.CIR: "rascene.Cir",
    Kind.WINDOW: "rascene.Window",
    Kind.SCENE: "rascene.Scene",
    Kind.STATUS: "rascene.DaemonStatus",
    Kind.RAW: "rascene.RawFrame",
    Kind.CALIBRATION: "rascene.Calibration",
    Kind.CONFIG: "rascene.ProcessingConfig",
}
_KINDS_BY_SCHEMA = {name: kind for kind, name in SCHEMA_NAMES.items()}

# Scalar type names of the layouts -> little-endian numpy formats.
SCALAR_FORMATS: dict[str, str] = {
    "u8": "<u1",
    "u16": "<u2",
    "u32": "<u4",
    "u64": "<u8",
    "i16": "<i2",
    "i32": "<i4",
    "i64": "<i8",
    "f32": "<f4",
    "f64": "<f8",
}


class RecordingError(ValueError):
    """A recording, one of its channels or one of its messages is not what this module reads."""


# ---------------------------------------------------------------------------------------------
# Layouts


def _int(value: Any, what: str, where: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise RecordingError(f"{where}: {what} is {value!r}, expected an integer >= {minimum}")
    return value


def layout_dtype(layout: Any, *, where: str = "layout") -> np.dtype[np.void]:
    """The structured dtype of one struct layout (`{"type_name", "size", "align", "fields"}`):
    the fields at their offsets, `itemsize` the struct's size, a field of count > 1 a subarray.
    Raises `RecordingError`, naming `where`, for a layout that is malformed or whose fields
    overlap or leave the struct."""
    if not isinstance(layout, Mapping):
        raise RecordingError(f"{where}: a layout is a JSON object, got {layout!r}")
    type_name = layout.get("type_name")
    if not isinstance(type_name, str):
        raise RecordingError(f"{where}: the layout has no type_name")
    where = f"{where} ({type_name})"
    size = _int(layout.get("size"), "size", where, 1)
    _int(layout.get("align"), "align", where, 1)
    fields = layout.get("fields")
    if not isinstance(fields, list) or not fields:
        raise RecordingError(f"{where}: fields is {fields!r}, expected a non-empty list")
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    spans: list[tuple[int, int, str]] = []
    for field in fields:
        if not isinstance(field, Mapping) or not isinstance(field.get("name"), str):
            raise RecordingError(f"{where}: a field without a name: {field!r}")
        name: str = field["name"]
        if name in names:
            raise RecordingError(f"{where}: field {name} appears twice")
        scalar = field.get("type")
        if scalar not in SCALAR_FORMATS:
            raise RecordingError(
                f"{where}: field {name} has type {scalar!r}, expected one of "
                f"{', '.join(SCALAR_FORMATS)}"
            )
        offset = _int(field.get("offset"), f"the offset of {name}", where, 0)
        count = _int(field.get("count"), f"the count of {name}", where, 1)
        element_format = SCALAR_FORMATS[scalar]
        end = offset + np.dtype(element_format).itemsize * count
        if end > size:
            raise RecordingError(f"{where}: field {name} ends at byte {end}, the struct has {size}")
        names.append(name)
        formats.append(element_format if count == 1 else (element_format, (count,)))
        offsets.append(offset)
        spans.append((offset, end, name))
    spans.sort()
    for (_, end, before), (start, _, after) in itertools.pairwise(spans):
        if start < end:
            raise RecordingError(f"{where}: field {after} at byte {start} overlaps {before}")
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": size})


@dataclass(frozen=True)
class MessageLayout:
    """What a native channel's schema says: the header's dtype, then the payload element's."""

    header_type: str
    header: np.dtype[np.void]
    # A scalar name ("f32") or the element struct's type name ("rascene::Point").
    element_type: str
    element: np.dtype[Any]

    def split(
        self, data: bytes | bytearray | memoryview, *, topic: str = "message"
    ) -> tuple[np.void, npt.NDArray[Any]]:
        """One message as (header, payload): a structured scalar and a 1-d array of whole
        elements, both read-only views of `data`. Raises `RecordingError`, naming `topic`,
        when the message is not one header and whole elements."""
        size = len(data)
        header_size, element_size = self.header.itemsize, self.element.itemsize
        if size < header_size or (size - header_size) % element_size:
            raise RecordingError(
                f"{topic}: a message of {size} bytes is not a {header_size}-byte "
                f"{self.header_type} followed by whole {element_size}-byte {self.element_type} "
                f"elements"
            )
        header = np.frombuffer(data, dtype=self.header, count=1)[0]
        payload = np.frombuffer(data, dtype=self.element, offset=header_size)
        return header, payload


def parse_schema(data: bytes | str | Mapping[str, Any], *, topic: str = "schema") -> MessageLayout:
    """The `MessageLayout` of a `rascene.layout+json` schema (its bytes, text or parsed JSON).
    Raises `RecordingError`, naming `topic`, for a schema it cannot read."""
    if isinstance(data, Mapping):
        schema: Any = data
    else:
        try:
            schema = json.loads(data)
        except (ValueError, UnicodeDecodeError) as error:
            raise RecordingError(f"{topic}: the schema is not JSON ({error})") from error
    if not isinstance(schema, Mapping) or "header" not in schema:
        raise RecordingError(f"{topic}: the schema has no header layout")
    payload = schema.get("payload")
    if not isinstance(payload, Mapping) or "element" not in payload:
        raise RecordingError(f"{topic}: the schema has no payload element")
    header = layout_dtype(schema["header"], where=f"{topic} header")
    element = payload["element"]
    if isinstance(element, str):
        if element not in SCALAR_FORMATS:
            raise RecordingError(
                f"{topic}: payload element {element!r} is not one of {', '.join(SCALAR_FORMATS)}"
            )
        return MessageLayout(
            schema["header"]["type_name"], header, element, np.dtype(SCALAR_FORMATS[element])
        )
    element_dtype = layout_dtype(element, where=f"{topic} payload element")
    return MessageLayout(schema["header"]["type_name"], header, element["type_name"], element_dtype)


_Struct = TypeVar("_Struct", bound=ctypes.Structure)


def to_ctypes(header: np.void, cls: type[_Struct], prefix: str = "") -> _Struct:
    """A ctypes mirror filled from a schema-built header, field by field by name (so a layout
    that moved fields still converts). An array of structs (a window's `slots`) is named
    element by element in the schema: `slots[0].sequence`, ... Raises `ValueError` when the
    header lacks a field of `cls` or an array field has another length."""
    names = header.dtype.names or ()

    def is_struct_array(ctype: Any) -> bool:
        return issubclass(ctype, ctypes.Array) and issubclass(ctype._type_, ctypes.Structure)

    def present(name: str, ctype: Any) -> bool:
        if is_struct_array(ctype):
            return any(n.startswith(f"{prefix}{name}[0].") for n in names)
        return f"{prefix}{name}" in names

    missing = [name for name, ctype, *_ in cls._fields_ if not present(name, ctype)]
    if missing:
        raise ValueError(f"the header has no field {', '.join(missing)} of {cls.__name__}")
    out = cls()
    for name, ctype, *_ in cls._fields_:
        if is_struct_array(ctype):
            elements = [
                to_ctypes(header, ctype._type_, f"{prefix}{name}[{i}].")
                for i in range(ctype._length_)
            ]
            setattr(out, name, ctype(*elements))
            continue
        value = np.asarray(header[f"{prefix}{name}"])
        if issubclass(ctype, ctypes.Array):
            if value.shape != (ctype._length_,):
                raise ValueError(
                    f"field {name} has shape {value.shape}; {cls.__name__} has {ctype._length_}"
                )
            setattr(out, name, ctype(*value.tolist()))
        else:
            setattr(out, name, value.item())
    return out


# ---------------------------------------------------------------------------------------------
# Payload helpers


def radio_frame_header(header: np.void) -> RadioFrameHeader:
    """A radio frame message's header as the `RadioFrameHeader` mirror, checked like a live
    frame's (`validate_header`), for `range_axis_m`, `strongest_cell` and the like."""
    converted = to_ctypes(header, RadioFrameHeader)
    validate_header(converted)
    return converted


def radio_frame_cells(
    header: np.void | RadioFrameHeader, payload: npt.NDArray[Any]
) -> npt.NDArray[np.float32]:
    """A radio frame message's payload as the cube of shape (n_range, n_elevation, n_azimuth),
    from the header's dims (no copy)."""
    if isinstance(header, np.void):
        header = radio_frame_header(header)
    else:
        validate_header(header)
    if payload.dtype != np.float32:
        raise ValueError(f"radio frame payload of {payload.dtype}, expected float32")
    if payload.size != header.number_of_elements:
        raise ValueError(
            f"radio frame payload of {payload.size} values; the header says "
            f"{header.number_of_elements}"
        )
    return payload.reshape(header.shape)


def radio_frame(message: "RecordedMessage") -> RadioFrame:
    """A recorded radio frame as the `RadioFrame` a live subscriber yields (ctypes header,
    float32 cube; the cube is a read-only view of the message)."""
    header = radio_frame_header(message.header)
    return RadioFrame(header, radio_frame_cells(header, message.payload))


# What `decode` makes of a per-frame message: the type a live subscriber of its service yields.
Sample = (
    RadioFrame | voxel_grid.VoxelGrid | points.Points | cir.Cirs | window.Window | scene.Scene
)

# The kinds `decode` and `Recording.frames` give typed samples of.
TYPED_KINDS = (Kind.RADIO_FRAME, Kind.VOXEL_GRID, Kind.POINTS, Kind.CIR, Kind.WINDOW, Kind.SCENE)


def decode(message: "RecordedMessage") -> Sample:
    """A recorded radio frame, voxel grid, point cloud, CIR, window or scene as the typed sample a live
    subscriber of its service yields (`rascene.subscriber`), so that the same code reads both;
    arrays are read-only views of the message. Raises `ValueError` for another kind."""
    if message.kind == Kind.RADIO_FRAME:
        return radio_frame(message)
    if message.kind == Kind.VOXEL_GRID:
        header = to_ctypes(message.header, voxel_grid.VoxelGridHeader)
        return voxel_grid.voxel_grid(header, message.payload)
    if message.kind == Kind.POINTS:
        return points.points(to_ctypes(message.header, points.PointsHeader), message.payload)
    if message.kind == Kind.CIR:
        return cir.cirs(to_ctypes(message.header, cir.CirHeader), message.payload)
    if message.kind == Kind.WINDOW:
        return window.window(to_ctypes(message.header, window.WindowHeader), message.payload)
    if message.kind == Kind.SCENE:
        return scene.scene(to_ctypes(message.header, scene.SceneHeader), message.payload)
    raise ValueError(
        f"{message.topic}: no typed sample for kind {message.kind}; accepted: "
        + ", ".join(TYPED_KINDS)
    )


class RawFrameParts(NamedTuple):
    """The payload of a `<prefix>/raw` message."""

    # The Rx burst: symbols * samples_per_symbol samples of (I, Q), int16.
    rx_iq: npt.NDArray[np.int16]
    # The exact X(k) of the sensing symbols, shape (sent_symbols, valid_subcarriers): every
    # symbol's, payload or fill pattern, any schedule ((0, valid_subcarriers) only in
    # recordings made before the X was always written: then the fill pattern).
    sent_x: npt.NDArray[np.complex64]

    def rx_complex(self) -> npt.NDArray[np.complex64]:
        """The Rx burst as complex64 I + jQ (ADC counts), one value per sample (a copy)."""
        return self.rx_iq.astype(np.float32).view(np.complex64)[:, 0]


def raw_frame_parts(header: np.void, payload: npt.NDArray[Any]) -> RawFrameParts:
    """Splits a raw frame message's payload (bytes, as recorded) into the Rx burst and the
    exact X, checking the sizes against the header. No copy."""
    if int(header["magic"]) != RAW_MAGIC:
        raise ValueError(f"not a raw frame header: magic {int(header['magic']):#x}")
    rx_bytes = int(header["rx_bytes"])
    samples = int(header["symbols"]) * int(header["samples_per_symbol"])
    sent_symbols, subcarriers = int(header["sent_symbols"]), int(header["valid_subcarriers"])
    if rx_bytes != 4 * samples:
        raise ValueError(
            f"raw frame {int(header['sequence'])}: rx_bytes {rx_bytes}, but {header['symbols']} "
            f"symbols of {header['samples_per_symbol']} samples are {4 * samples} bytes"
        )
    data = np.ascontiguousarray(payload).reshape(-1).view(np.uint8)
    expected = rx_bytes + 8 * sent_symbols * subcarriers
    if data.size != expected or int(header["number_of_elements"]) != expected:
        raise ValueError(
            f"raw frame {int(header['sequence'])}: {data.size} payload bytes, number_of_elements "
            f"{int(header['number_of_elements'])}; rx_bytes and {sent_symbols} x {subcarriers} "
            f"complex64 X make {expected}"
        )
    rx_iq = data[:rx_bytes].view("<i2").reshape(samples, 2)
    sent_x = data[rx_bytes:].view("<c8").reshape(sent_symbols, subcarriers)
    return RawFrameParts(rx_iq, sent_x)


# ---------------------------------------------------------------------------------------------
# The recording


@dataclass(frozen=True)
class Channel:
    """One channel of a recording."""

    id: int
    topic: str
    message_encoding: str
    # 0: none.
    schema_id: int
    schema_name: str | None
    schema_encoding: str | None
    metadata: Mapping[str, str]
    # From the summary's statistics; None when the file has none.
    message_count: int | None
    # The service this native channel records, from its schema name; None for other channels
    # and for a native channel of a schema this module does not know (still readable).
    kind: Kind | None

    @property
    def native(self) -> bool:
        """A channel of the daemon's `#[repr(C)]` samples (message encoding `rascene.repr-c`)."""
        return self.message_encoding == MESSAGE_ENCODING


class RecordedMessage(NamedTuple):
    """One message of a native channel: its sample's header and payload."""

    topic: str
    kind: Kind | None
    # When the recorder received it, CLOCK_REALTIME ns.
    log_time_ns: int
    # The sample's own sys_timestamp_ns (frame start for the per-frame services).
    publish_time_ns: int
    # Structured scalar, dtype from the schema (fields by name: header["sequence"]).
    header: np.void
    # 1-d array of the schema's element (float32, uint8, or a structured dtype for points).
    payload: npt.NDArray[Any]


class DecodedMessage(NamedTuple):
    """One message of a Foxglove channel, decoded."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    # The protobuf message (foxglove.PointCloud or foxglove.FrameTransform).
    message: Any


class Recording:
    """An open recording; use `open_recording` as a context manager."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        try:
            from mcap.reader import make_reader
        except ImportError as error:
            raise ImportError(
                f"reading recordings needs the mcap package: {_INSTALL_HINT}"
            ) from error

        self.path = os.fspath(path)
        self._file: IO[bytes] = open(self.path, "rb")  # noqa: SIM115 (closed by close())
        try:
            self._refuse_unfinished()
            # Every chunk's CRC is checked as it is read: a damaged chunk raises, never yields.
            self._reader: McapReader = make_reader(self._file, validate_crcs=True)
            header = self._reader.get_header()
            self.profile: str = header.profile
            self.library: str = header.library
            schemas, channels, counts = self._read_summary()
            self.metadata_records: dict[str, dict[str, str]] = {
                record.name: dict(record.metadata) for record in self._reader.iter_metadata()
            }
        except Exception:
            self._file.close()
            raise
        self._schemas = schemas
        self.channels: dict[str, Channel] = {}
        for channel in sorted(channels.values(), key=lambda c: c.id):
            schema = schemas.get(channel.schema_id)
            kind = None
            if channel.message_encoding == MESSAGE_ENCODING and schema is not None:
                kind = _KINDS_BY_SCHEMA.get(schema.name)
            self.channels[channel.topic] = Channel(
                id=channel.id,
                topic=channel.topic,
                message_encoding=channel.message_encoding,
                schema_id=channel.schema_id,
                schema_name=None if schema is None else schema.name,
                schema_encoding=None if schema is None else schema.encoding,
                metadata=dict(channel.metadata),
                message_count=counts.get(channel.id),
                kind=kind,
            )
        self._layouts: dict[str, MessageLayout] = {}

    def _refuse_unfinished(self) -> None:
        size = os.fstat(self._file.fileno()).st_size
        self._file.seek(max(0, size - len(_MCAP_MAGIC)))
        if size < 2 * len(_MCAP_MAGIC) or self._file.read() != _MCAP_MAGIC:
            raise RecordingError(
                f"{self.path}: not finished ({size} bytes, no MCAP footer: the recorder was killed "
                f"or the disk filled); `rascene recover {self.path} -o FIXED.mcap` writes a "
                "well-formed copy of every complete chunk"
            )
        self._file.seek(0)

    def _damaged(self, error: Exception) -> RecordingError:
        return RecordingError(
            f"{self.path}: damaged ({type(error).__name__}: {error}); `rascene recover "
            f"{self.path} -o FIXED.mcap` writes a copy without the damaged chunks"
        )

    def _read_summary(
        self,
    ) -> tuple[dict[int, "McapSchema"], dict[int, "McapChannel"], dict[int, int]]:
        summary = self._reader.get_summary()
        if summary is not None:
            counts = dict(summary.statistics.channel_message_counts) if summary.statistics else {}
            return dict(summary.schemas), dict(summary.channels), counts
        # No summary section: find the schemas and channels in the data section.
        from mcap.records import Channel as McapChannel
        from mcap.records import Schema as McapSchema
        from mcap.stream_reader import StreamReader

        self._file.seek(0)
        schemas: dict[int, McapSchema] = {}
        channels: dict[int, McapChannel] = {}
        for record in StreamReader(self._file).records:
            if isinstance(record, McapSchema):
                schemas[record.id] = record
            elif isinstance(record, McapChannel):
                channels[record.id] = record
        return schemas, channels, {}

    @property
    def metadata(self) -> dict[str, str]:
        """The `rascene.recording` metadata (prefix, started_unix_ns, frames, frames_lost, raw,
        recorder), all strings; empty when the file has none."""
        return self.metadata_records.get(METADATA_NAME, {})

    @property
    def reader(self) -> "McapReader":
        """The underlying `mcap` reader, for anything this class does not cover."""
        return self._reader

    def topics(self) -> list[str]:
        """Every channel's topic, in channel order."""
        return list(self.channels)

    def _channel(self, topic: str) -> Channel:
        channel = self.channels.get(topic)
        if channel is None:
            raise RecordingError(
                f"{topic}: no such channel in {self.path} (it has {', '.join(self.channels)})"
            )
        return channel

    def layout(self, topic: str) -> MessageLayout:
        """The layout of native channel `topic`, from its schema. Raises `RecordingError`
        naming the topic for a channel that is not native or whose schema it cannot read."""
        cached = self._layouts.get(topic)
        if cached is not None:
            return cached
        channel = self._channel(topic)
        if not channel.native:
            raise RecordingError(
                f"{topic}: message encoding {channel.message_encoding!r} is not "
                f"{MESSAGE_ENCODING!r} (read the Foxglove channels with foxglove_messages())"
            )
        schema = self._schemas.get(channel.schema_id)
        if schema is None:
            raise RecordingError(f"{topic}: a {MESSAGE_ENCODING} channel without a schema")
        if schema.encoding != SCHEMA_ENCODING:
            raise RecordingError(
                f"{topic}: unknown schema encoding {schema.encoding!r} of schema {schema.name!r} "
                f"(this reader knows {SCHEMA_ENCODING!r})"
            )
        layout = parse_schema(schema.data, topic=topic)
        self._layouts[topic] = layout
        return layout

    def _select(
        self, kinds: Iterable[Kind | str] | None, topics: Iterable[str] | str | None
    ) -> list[Channel]:
        if isinstance(topics, str):
            topics = [topics]
        if topics is None:
            selected = [channel for channel in self.channels.values() if channel.native]
        else:
            selected = [self._channel(topic) for topic in topics]
        if kinds is not None:
            try:
                wanted = {Kind(kind) for kind in kinds}
            except ValueError as error:
                raise RecordingError(
                    f"{error}; the kinds are {', '.join(kind.value for kind in Kind)}"
                ) from None
            selected = [channel for channel in selected if channel.kind in wanted]
        for channel in selected:
            self.layout(channel.topic)  # refuses a channel it cannot read, before any message
        return selected

    def messages(
        self,
        kinds: Iterable[Kind | str] | None = None,
        topics: Iterable[str] | str | None = None,
        *,
        log_time_order: bool = True,
    ) -> Iterator[RecordedMessage]:
        """The messages of the native channels (all by default; those of `kinds` and/or of
        `topics`), in log time order (or in file order). Checks every selected channel's schema
        before the first message, and every message's size as it goes (`RecordingError`)."""
        selected = self._select(kinds, topics)
        by_id = {channel.id: channel for channel in selected}
        layouts = {channel.id: self.layout(channel.topic) for channel in selected}

        def generate() -> Iterator[RecordedMessage]:
            if not selected:
                return
            for _, mcap_channel, message in self._checked(
                self._reader.iter_messages(
                    topics=[channel.topic for channel in selected], log_time_order=log_time_order
                )
            ):
                channel = by_id[mcap_channel.id]
                header, payload = layouts[channel.id].split(message.data, topic=channel.topic)
                yield RecordedMessage(
                    channel.topic,
                    channel.kind,
                    message.log_time,
                    message.publish_time,
                    header,
                    payload,
                )

        return generate()

    def frames(self, kind: Kind | str, *, log_time_order: bool = True) -> Iterator[Sample]:
        """The messages of `kind` (radio_frame, voxel_grid, points, cir or window), decoded as a
        live subscriber's `frames()` yields them (`decode`)."""
        kind = Kind(kind)
        if kind not in TYPED_KINDS:
            accepted = ", ".join(TYPED_KINDS)
            raise ValueError(f"no typed samples for kind {kind}; accepted: {accepted}")
        return (decode(m) for m in self.messages(kinds=[kind], log_time_order=log_time_order))

    def foxglove_messages(
        self, topics: Iterable[str] | str | None = None, *, log_time_order: bool = True
    ) -> Iterator[DecodedMessage]:
        """The messages of the protobuf channels (by default every one: the Foxglove cells and
        pose), decoded with `mcap_protobuf` (package mcap-protobuf-support)."""
        try:
            from mcap_protobuf.decoder import DecoderFactory
        except ImportError as error:
            raise ImportError(
                f"decoding the Foxglove channels needs mcap-protobuf-support: {_INSTALL_HINT}"
            ) from error
        if isinstance(topics, str):
            topics = [topics]
        if topics is None:
            topics = [c.topic for c in self.channels.values() if c.message_encoding == "protobuf"]
        else:
            topics = list(topics)
            for topic in topics:
                channel = self._channel(topic)
                if channel.message_encoding != "protobuf":
                    raise RecordingError(
                        f"{topic}: message encoding {channel.message_encoding!r} is not protobuf"
                    )
        factory = DecoderFactory()
        decoders: dict[int, Any] = {}

        def generate() -> Iterator[DecodedMessage]:
            if not topics:
                return
            for schema, channel, message in self._checked(
                self._reader.iter_messages(topics=topics, log_time_order=log_time_order)
            ):
                decoder = decoders.get(channel.id)
                if decoder is None:
                    decoder = factory.decoder_for(channel.message_encoding, schema)
                    if decoder is None:
                        raise RecordingError(f"{channel.topic}: no protobuf schema to decode with")
                    decoders[channel.id] = decoder
                yield DecodedMessage(
                    channel.topic, message.log_time, message.publish_time, decoder(message.data)
                )

        return generate()

    def _checked(self, messages: Iterator[Any]) -> Iterator[Any]:
        """`messages`, with the reader's errors (a CRC mismatch, a chunk that does not
        decompress, a record it cannot parse) raised as `RecordingError` naming the file and
        the way out. Only the mcap reader runs in here: every error is about the file."""
        try:
            yield from messages
        except Exception as error:  # noqa: BLE001 (zstandard, lz4 and mcap raise their own)
            raise self._damaged(error) from error

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Opens a recording of `rascene record`.

    Example::

        with open_recording("run.mcap") as recording:
            print(recording.metadata["frames"], recording.topics())
            for message in recording.messages(kinds=["radio_frame"]):
                header, cube = radio_frame(message)
    """
    return Recording(path)


def point_cloud_xyzi(cloud: Any) -> npt.NDArray[np.float32]:
    """The points of a decoded `foxglove.PointCloud` of the cells channel as a float32 array of
    shape (n, 4): x, y, z (m, sensor frame) and intensity (dB over the frame's noise floor)."""
    numeric_type = cloud.DESCRIPTOR.fields_by_name["fields"].message_type.enum_types_by_name
    float32 = numeric_type["NumericType"].values_by_name["FLOAT32"].number
    fields = [(field.name, field.offset, field.type) for field in cloud.fields]
    expected = [(name, 4 * i, float32) for i, name in enumerate(["x", "y", "z", "intensity"])]
    if fields != expected or cloud.point_stride != 16:
        raise ValueError(
            f"not a cells cloud: stride {cloud.point_stride}, fields {fields} (expected x, y, z, "
            "intensity as float32 at 0, 4, 8, 12, stride 16)"
        )
    data = bytes(cloud.data)
    if len(data) % 16:
        raise ValueError(f"a cloud of {len(data)} bytes is not whole 16-byte points")
    return np.frombuffer(data, dtype="<f4").reshape(-1, 4)
