"""The ctypes DaemonStatus must be byte-identical to the daemon's #[repr(C)] one."""

import ctypes

from rascene.status import MAGIC, DaemonStatus

# proto/src/status.rs, test `layout_is_pinned`, and proto/MESSAGES.md.
OFFSETS = {
    "sequence": 8,
    "frames_per_s": 32,
    "dropped_processing_behind": 72,
    "dma_resets": 136,
    "temperature_c": 144,
    "flags": 152,
    "payload_accepted_packets": 160,
    "payload_comm_dma_faults": 208,
}


def test_size_alignment_and_offsets() -> None:
    assert ctypes.sizeof(DaemonStatus) == 216
    assert ctypes.alignment(DaemonStatus) == 8
    for name, offset in OFFSETS.items():
        assert getattr(DaemonStatus, name).offset == offset, name


def test_type_name_and_magic() -> None:
    assert DaemonStatus.type_name() == "rascene::DaemonStatus"
    assert MAGIC.to_bytes(4, "big") == b"RSTA"
