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
    "run_latency_p99_ms": 216,
    "run_processing_max_ms": 248,
    "clock_est_error_us": 256,
    "clock_sources": 280,
    "board_clock_steps": 304,
}


def test_size_alignment_and_offsets() -> None:
    assert ctypes.sizeof(DaemonStatus) == 312
    assert ctypes.alignment(DaemonStatus) == 8
    for name, offset in OFFSETS.items():
        assert getattr(DaemonStatus, name).offset == offset, name


def test_type_name_and_magic() -> None:
    assert DaemonStatus.type_name() == "rascene::DaemonStatus"
    assert MAGIC.to_bytes(4, "big") == b"RSTA"


def publish_statuses(prefix: str, statuses: list[DaemonStatus]) -> tuple[object, object]:
    """A `<prefix>/status` service with the daemon's QoS, and the statuses sent on it."""
    import iceoryx2 as iox2

    from rascene.status import HISTORY_SIZE, SUBSCRIBER_MAX_BUFFER_SIZE, status_service_name

    node = (
        iox2.NodeBuilder.new()
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )
    service = (
        node.service_builder(iox2.ServiceName.new(status_service_name(prefix)))
        .publish_subscribe(iox2.Slice[ctypes.c_uint8])
        .user_header(DaemonStatus)
        .enable_safe_overflow(True)
        .history_size(HISTORY_SIZE)
        .subscriber_max_buffer_size(SUBSCRIBER_MAX_BUFFER_SIZE)
        .max_subscribers(16)
        .max_publishers(1)
        .create()
    )
    publisher = service.publisher_builder().initial_max_slice_len(1).create()
    for status in statuses:
        sample = publisher.loan_slice_uninit(0)
        ctypes.memmove(sample.user_header_ptr, ctypes.byref(status), ctypes.sizeof(status))
        sample.assume_init().send()
    return node, publisher


def test_status_subscriber_gets_the_newest_status_and_refuses_a_foreign_one(prefix: str) -> None:
    from rascene.status import RF_ON, VERSION, StatusSubscriber

    statuses = [
        DaemonStatus(magic=MAGIC, version=VERSION, sequence=s, frames_per_s=9.5 + s, flags=RF_ON)
        for s in range(3)
    ]
    node, publisher = publish_statuses(prefix, statuses[:1])
    try:
        # The daemon publishes once a second; a new subscriber's first receive comes with the
        # publisher's next send (history 1 included). Of those pending, the newest wins.
        with StatusSubscriber(prefix) as subscriber:
            assert subscriber.try_latest() is None
            for status in statuses[1:]:
                sample = publisher.loan_slice_uninit(0)
                ctypes.memmove(sample.user_header_ptr, ctypes.byref(status), ctypes.sizeof(status))
                sample.assume_init().send()
            newest = subscriber.latest(timeout_s=2.0)
            assert (newest.sequence, newest.frames_per_s, newest.flags) == (2, 11.5, RF_ON)
            assert subscriber.try_latest() is None
            foreign = DaemonStatus(magic=0x12345678, version=VERSION)
            sample = publisher.loan_slice_uninit(0)
            ctypes.memmove(sample.user_header_ptr, ctypes.byref(foreign), ctypes.sizeof(foreign))
            sample.assume_init().send()
            try:
                subscriber.try_latest()
            except ValueError as error:
                assert "magic 0x12345678" in str(error)
            else:
                raise AssertionError("a foreign status was accepted")
    finally:
        publisher.delete()  # type: ignore[attr-defined]
        del node


def test_status_subscriber_names_a_missing_daemon(prefix: str) -> None:
    from rascene import ServiceUnavailableError
    from rascene.status import StatusSubscriber

    try:
        StatusSubscriber(prefix)
    except ServiceUnavailableError as error:
        assert f"{prefix}/status" in str(error) and "is rascened running" in str(error)
    else:
        raise AssertionError("opened a status service nobody created")
