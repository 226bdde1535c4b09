"""The daemon's figures once a second on `<prefix>/status` (`proto/src/status.rs`).

Payload: an empty u8 slice; the figures are the user header `DaemonStatus`, byte-identical to
the `#[repr(C)]` Rust struct (312 bytes, alignment 8). The same figures as `rascene status`.
"""

import ctypes
import time

import iceoryx2 as iox2

from .subscriber import ServiceUnavailableError

MAGIC = 0x52535441  # ASCII "RSTA" as a big-endian u32
VERSION = 3  # 2: the run's latency tail (run_*) appended; 3: the clocks

RF_ON = 1 << 0
RF_REQUESTED = 1 << 1
CALIBRATED = 1 << 2
PAYLOAD = 1 << 3
SIMULATED = 1 << 4
SENSING_STOPPED = 1 << 5
CLOCK_SYNCHRONISED = 1 << 6
BOARD_CLOCK_SETTLED = 1 << 7

# Bits of `DaemonStatus.clock_sources`: the time daemons seen running.
CLOCK_SOURCES = {
    "chronyd": 1 << 0,
    "ntpd": 1 << 1,
    "systemd-timesyncd": 1 << 2,
    "ptp4l": 1 << 3,
    "phc2sys": 1 << 4,
    "timemaster": 1 << 5,
}

# QoS of `<prefix>/status` (rascene_proto::status::QOS); subscribers only open it.
HISTORY_SIZE = 1
SUBSCRIBER_MAX_BUFFER_SIZE = 4


def status_service_name(prefix: str = "rascene") -> str:
    return f"{prefix}/status"


class DaemonStatus(ctypes.Structure):
    """The daemon's figures at one instant."""

    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("sys_timestamp_ns", ctypes.c_uint64),
        ("frames_published", ctypes.c_uint64),
        ("frames_per_s", ctypes.c_double),
        ("latency_p50_ms", ctypes.c_double),
        ("latency_max_ms", ctypes.c_double),
        ("processing_p50_ms", ctypes.c_double),
        ("processing_max_ms", ctypes.c_double),
        ("dropped_processing_behind", ctypes.c_uint64),
        ("lost_in_sequence", ctypes.c_uint64),
        ("publish_errors", ctypes.c_uint64),
        ("timeouts", ctypes.c_uint64),
        ("dma_errors", ctypes.c_uint64),
        ("core_errors", ctypes.c_uint64),
        ("short_transfers", ctypes.c_uint64),
        ("missed_interrupts", ctypes.c_uint64),
        ("dma_resets", ctypes.c_uint64),
        # NaN before the first reading.
        ("temperature_c", ctypes.c_double),
        ("flags", ctypes.c_uint64),
        ("payload_accepted_packets", ctypes.c_uint64),
        ("payload_accepted_bytes", ctypes.c_uint64),
        ("payload_refused_packets", ctypes.c_uint64),
        ("payload_sent_packets", ctypes.c_uint64),
        ("payload_sent_bytes", ctypes.c_uint64),
        ("payload_resent_packets", ctypes.c_uint64),
        ("payload_comm_dma_faults", ctypes.c_uint64),
        # Over every frame since the daemon started (a histogram, 0.1 % resolution), ms.
        ("run_latency_p99_ms", ctypes.c_double),
        ("run_latency_p999_ms", ctypes.c_double),
        ("run_latency_max_ms", ctypes.c_double),
        ("run_processing_p99_ms", ctypes.c_double),
        ("run_processing_max_ms", ctypes.c_double),
        # The system clock as the kernel disciplines it, µs (NaN: unknown).
        ("clock_est_error_us", ctypes.c_double),
        ("clock_max_error_us", ctypes.c_double),
        ("clock_offset_us", ctypes.c_double),
        ("clock_sources", ctypes.c_uint64),
        # The board/system clock mapping.
        ("board_clock_jitter_us", ctypes.c_double),
        ("board_clock_drift_ppm", ctypes.c_double),
        ("board_clock_steps", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "rascene::DaemonStatus"


class StatusSubscriber:
    """The daemon's figures as `<prefix>/status` publishes them, once a second.

    A new subscriber gets its first status with the daemon's next one (within a
    second; the service's history of 1 comes with it), then every second::

        with StatusSubscriber("rascene") as status:
            figures = status.latest()
            print(figures.frames_per_s, bool(figures.flags & RF_ON))
    """

    def __init__(self, prefix: str = "rascene") -> None:
        self.service_name = status_service_name(prefix)
        self._node = (
            iox2.NodeBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        try:
            service = (
                self._node.service_builder(iox2.ServiceName.new(self.service_name))
                .publish_subscribe(iox2.Slice[ctypes.c_uint8])
                .user_header(DaemonStatus)
                .open()
            )
        except iox2.PublishSubscribeOpenError as error:
            raise ServiceUnavailableError(
                self.service_name, "publish-subscribe", str(error)
            ) from error
        self._subscriber = service.subscriber_builder().create()
        self._closed = False

    def __enter__(self) -> "StatusSubscriber":
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def close(self) -> None:
        """Release the port; the subscriber cannot be used afterwards."""
        if not self._closed:
            self._closed = True
            self._subscriber.delete()

    def try_latest(self) -> DaemonStatus | None:
        """The newest pending status (older pending ones are dropped), or `None`."""
        if self._closed:
            raise RuntimeError(f"subscriber of '{self.service_name}' is closed")
        latest = None
        while (sample := self._subscriber.receive()) is not None:
            try:
                latest = DaemonStatus.from_buffer_copy(sample.user_header().contents)
            finally:
                sample.delete()
        if latest is not None and (latest.magic, latest.version) != (MAGIC, VERSION):
            raise ValueError(
                f"{self.service_name}: magic {latest.magic:#010x} version {latest.version}; "
                f"expected {MAGIC:#010x} version {VERSION}"
            )
        return latest

    def latest(self, timeout_s: float = 2.0) -> DaemonStatus:
        """The newest status, waiting up to `timeout_s` for one (the daemon sends one a second)."""
        deadline = time.monotonic() + timeout_s
        while (status := self.try_latest()) is None:
            if time.monotonic() >= deadline:
                raise TimeoutError(f"no status on service '{self.service_name}' within {timeout_s} s")
            time.sleep(0.02)
        return status
