"""The stamped sensor pose `rascened` reads on `<prefix>/pose`, and a publisher for trackers.

A tracker (SLAM, motion capture) publishes one `StampedPose` per sample on the
board clock; `rascened` with `[pose] source = "service"` interpolates each radio
frame's pose from them. The layout must stay byte-identical to the `#[repr(C)]`
Rust struct (`proto/src/pose.rs`); the QoS below is the one both sides create
or open the service with (`proto/MESSAGES.md`).
"""

import ctypes
from collections.abc import Sequence

import iceoryx2 as iox2

MAGIC = 0x52415354  # ASCII "RAST" as a big-endian u32
VERSION = 1

# Flag bit 0: this pose does not continue the earlier ones (the daemon forgets them).
RESET = 1 << 0

# QoS of `<prefix>/pose` (rascene_proto::pose::qos).
SAFE_OVERFLOW = True
HISTORY_SIZE = 0
SUBSCRIBER_MAX_BUFFER_SIZE = 256
MAX_SUBSCRIBERS = 8
MAX_PUBLISHERS = 1


def pose_service_name(prefix: str = "rascene") -> str:
    """Name of the pose input service for `prefix`."""
    return f"{prefix}/pose"


class StampedPose(ctypes.Structure):
    """One sensor pose at one instant (88 bytes, alignment 8)."""

    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        # The tracker's own counter.
        ("sequence", ctypes.c_uint64),
        # Board clock (the radio frames' hw_timestamp_ns), strictly increasing.
        ("timestamp_ns", ctypes.c_uint64),
        ("flags", ctypes.c_uint64),
        # Sensor pose in the world frame: world = position + orientation * sensor.
        ("position_m", ctypes.c_double * 3),
        ("orientation_xyzw", ctypes.c_double * 4),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; it must equal the Rust `#[type_name(...)]`."""
        return "rascene::StampedPose"


def stamped_pose(
    timestamp_ns: int,
    position_m: Sequence[float],
    orientation_xyzw: Sequence[float],
    *,
    sequence: int = 0,
    flags: int = 0,
) -> StampedPose:
    """A `StampedPose` with the magic and version filled in."""
    return StampedPose(
        magic=MAGIC,
        version=VERSION,
        sequence=sequence,
        timestamp_ns=timestamp_ns,
        flags=flags,
        position_m=(ctypes.c_double * 3)(*position_m),
        orientation_xyzw=(ctypes.c_double * 4)(*orientation_xyzw),
    )


class PosePublisher:
    """Publishes poses on `<prefix>/pose`, whether or not `rascened` runs yet.

    The service is opened or created with the daemon's QoS, so either may start
    first. Sending never waits for the daemon (safe overflow).
    """

    def __init__(self, prefix: str = "rascene") -> None:
        self.service_name = pose_service_name(prefix)
        self._node = (
            iox2.NodeBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        self._service = (
            self._node.service_builder(iox2.ServiceName.new(self.service_name))
            .publish_subscribe(StampedPose)
            .enable_safe_overflow(SAFE_OVERFLOW)
            .history_size(HISTORY_SIZE)
            .subscriber_max_buffer_size(SUBSCRIBER_MAX_BUFFER_SIZE)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_publishers(MAX_PUBLISHERS)
            .open_or_create()
        )
        self._publisher = self._service.publisher_builder().create()
        self._sequence = 0

    def __enter__(self) -> "PosePublisher":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def send(
        self,
        timestamp_ns: int,
        position_m: Sequence[float],
        orientation_xyzw: Sequence[float],
        *,
        flags: int = 0,
    ) -> None:
        """Publish the pose the sensor had at board time `timestamp_ns`."""
        pose = stamped_pose(
            timestamp_ns, position_m, orientation_xyzw, sequence=self._sequence, flags=flags
        )
        self._sequence += 1
        self._publisher.send_copy(pose)

    def close(self) -> None:
        self._publisher.delete()
