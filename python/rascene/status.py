"""The daemon's figures once a second on `<prefix>/status` (`proto/src/status.rs`).

Payload: an empty u8 slice; the figures are the user header `DaemonStatus`, byte-identical to
the `#[repr(C)]` Rust struct (216 bytes, alignment 8). The same figures as `rascene status`.
"""

import ctypes

MAGIC = 0x52535441  # ASCII "RSTA" as a big-endian u32
VERSION = 1

RF_ON = 1 << 0
RF_REQUESTED = 1 << 1
CALIBRATED = 1 << 2
PAYLOAD = 1 << 3
SIMULATED = 1 << 4
SENSING_STOPPED = 1 << 5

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
    ]

    @staticmethod
    def type_name() -> str:
        return "rascene::DaemonStatus"
