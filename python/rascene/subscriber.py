"""Subscribing to what `rascened` (or a replay) publishes over iceoryx2: every per-frame
output through one API, `frames()`, yielding typed samples whose numpy arrays are shaped by
their axes (`AXES`, `axes()`).

    with VoxelGridSubscriber("rascene") as grids:
        for grid in grids.frames(timeout_s=2.0):
            x_m = grid.axes()["x_m"]
"""

import ctypes
import time
from collections.abc import Callable, Iterator
from types import TracebackType
from typing import Any, Generic, TypeVar

import iceoryx2 as iox2
import numpy as np
import numpy.typing as npt

from . import cir, points, scene, voxel_grid, window
from .radio_frame import RadioFrame, RadioFrameError, RadioFrameHeader, validate_header

DEFAULT_PREFIX = "rascene"

# The payload of every sample: a dynamically sized slice of f32 (`[f32]` in Rust).
RadioFramePayload = iox2.Slice[ctypes.c_float]


def radio_frame_service_name(prefix: str = DEFAULT_PREFIX) -> str:
    """Name of both the publish-subscribe and the event service for `prefix`."""
    return f"{prefix}/radio_frame"


class ServiceUnavailableError(RuntimeError):
    """The daemon's services could not be opened."""

    def __init__(self, service_name: str, kind: str, reason: str) -> None:
        self.service_name = service_name
        self.reason = reason
        message = f"cannot open the {kind} service '{service_name}': {reason}"
        if reason == "DoesNotExist":
            message += (
                " (is rascened running, and does its --service-prefix match the prefix given here?)"
            )
        super().__init__(message)


def _deadline_after(timeout_s: float | None) -> float | None:
    return None if timeout_s is None else time.monotonic() + timeout_s


T = TypeVar("T")


class Subscriber(Generic[T]):
    """Receives the samples of one service `<prefix>/<suffix>` of one `rascened` instance (or
    replay), decoded into `T`.

    Both services of the name (publish-subscribe and event) are opened, never created: they
    exist only while the publisher runs, and it owns their configuration. Shared memory is
    created with mode 0600, so the subscriber has to run as the publisher's user.

    Use it as a context manager so its ports are released deterministically::

        with RadioFrameSubscriber() as subscriber:
            for header, data in subscriber.frames(timeout_s=2.0):
                ...
    """

    def __init__(
        self,
        prefix: str,
        suffix: str,
        element: Any,
        header_type: type[ctypes.Structure],
        decode: Callable[[Any, npt.NDArray[np.uint8]], T],
    ) -> None:
        self.service_name = f"{prefix}/{suffix}"
        self._element = element
        self._header_type = header_type
        self._decode = decode
        # The library must not take over SIGINT/SIGTERM of the host process
        # (iceoryx2's default would swallow Ctrl-C and SIGTERM); with handling
        # disabled Python raises KeyboardInterrupt as usual.
        self._node = (
            iox2.NodeBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        name = iox2.ServiceName.new(self.service_name)
        try:
            samples_service = (
                self._node.service_builder(name)
                .publish_subscribe(iox2.Slice[element])
                .user_header(header_type)
                .open()
            )
        except iox2.PublishSubscribeOpenError as error:
            raise ServiceUnavailableError(
                self.service_name, "publish-subscribe", str(error)
            ) from error
        try:
            event_service = self._node.service_builder(name).event().open()
        except iox2.EventOpenError as error:
            raise ServiceUnavailableError(self.service_name, "event", str(error)) from error

        self._subscriber = samples_service.subscriber_builder().create()
        self._listener = event_service.listener_builder().create()
        self._waitset = (
            iox2.WaitSetBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        self._guard = self._waitset.attach_notification(self._listener)
        self._closed = False

    def __enter__(self) -> "Subscriber[T]":
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Release the ports; the subscriber cannot be used afterwards."""
        if self._closed:
            return
        self._closed = True
        self._guard.delete()
        self._waitset.delete()
        self._listener.delete()
        self._subscriber.delete()

    def try_receive(self) -> T | None:
        """The oldest pending sample, or `None` if none is pending; never blocks.

        The returned header and arrays are copies: the shared-memory sample is
        released before this returns. Raises `ValueError` (`RadioFrameError` for
        radio frames) for a sample that breaks the contract (the sample is
        released all the same).
        """
        self._ensure_open()
        sample = self._subscriber.receive()
        if sample is None:
            return None
        try:
            header = self._header_type.from_buffer_copy(sample.user_header().contents)
            # Element count of the slice as the publisher loaned it. The Slice returned
            # by sample.payload() cannot be used for this: in iceoryx2 0.10.0 its len()
            # counts bytes, not elements (upstream issue #1533).
            size = sample.header.number_of_elements * ctypes.sizeof(self._element)
            shared = np.ctypeslib.as_array((ctypes.c_uint8 * size).from_address(sample.payload_ptr))
            decoded = self._decode(header, shared)
            # Decoded in place, then each array copied out whole (shaped, owning its memory).
            return type(decoded)(
                *(v.copy() if isinstance(v, np.ndarray) else v for v in decoded)  # type: ignore[call-arg]
            )
        finally:
            # Release now instead of whenever the last reference goes away (an
            # exception traceback keeps `sample` alive): a subscriber may borrow
            # only a few samples at once.
            sample.delete()

    def frames(self, timeout_s: float | None = 5.0) -> Iterator[T]:
        """Yield every sample, oldest first, as they arrive.

        All pending samples are yielded before waiting again. The publisher's queue
        per subscriber is short and drops the oldest sample when full, so a slow
        reader keeps seeing recent samples and notices the loss as a gap in
        `header.sequence`.

        Raises `TimeoutError` when nothing arrives for `timeout_s` seconds
        (counted from the start or from the last sample handed out); `None`
        waits forever.
        """
        deadline = _deadline_after(timeout_s)
        while True:
            received = self.try_receive()
            if received is not None:
                yield received
                deadline = _deadline_after(timeout_s)
                continue
            remaining_s = None if deadline is None else deadline - time.monotonic()
            if remaining_s is not None and remaining_s <= 0:
                raise TimeoutError(
                    f"nothing on service '{self.service_name}' within {timeout_s} s"
                )
            self._wait_for_notification(remaining_s)

    def _wait_for_notification(self, timeout_s: float | None) -> None:
        if timeout_s is None:
            self._waitset.wait_and_process()
        else:
            self._waitset.wait_and_process_with_timeout(iox2.Duration.from_secs_f64(timeout_s))
        # The WaitSet keeps waking up until the notifications are consumed. The
        # wait result needs no inspection: the only attachment is the listener,
        # and a timeout or an interrupting signal (raised by Python itself once
        # the wait returns) are handled by the caller's loop.
        self._listener.try_wait()

    def _ensure_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"subscriber of '{self.service_name}' is closed")


def _radio_frame(header: RadioFrameHeader, payload: npt.NDArray[np.uint8]) -> RadioFrame:
    validate_header(header)
    data = payload.view(np.float32)
    if data.size != header.number_of_elements:
        raise RadioFrameError(
            f"sample carries {data.size} f32 values, but its header says "
            f"number_of_elements = {header.number_of_elements}"
        )
    return RadioFrame(header=header, data=data.reshape(header.shape))


class RadioFrameSubscriber(Subscriber[RadioFrame]):
    """`<prefix>/radio_frame`: `RadioFrame(header, data)`, data of shape
    (n_range, n_elevation, n_azimuth)."""

    def __init__(self, prefix: str = DEFAULT_PREFIX) -> None:
        super().__init__(prefix, "radio_frame", ctypes.c_float, RadioFrameHeader, _radio_frame)


class VoxelGridSubscriber(Subscriber[voxel_grid.VoxelGrid]):
    """`<prefix>/voxel_grid` (`[outputs.voxel_grid]`): `VoxelGrid(header, data)`, data of
    shape (n_x, n_y, n_z)."""

    def __init__(self, prefix: str = DEFAULT_PREFIX) -> None:
        super().__init__(
            prefix,
            "voxel_grid",
            ctypes.c_float,
            voxel_grid.VoxelGridHeader,
            lambda header, payload: voxel_grid.voxel_grid(header, payload.view(np.float32)),
        )


class PointsSubscriber(Subscriber[points.Points]):
    """`<prefix>/points` (`[outputs.points]`): `Points(header, points)`, a structured array
    of `Point`."""

    def __init__(self, prefix: str = DEFAULT_PREFIX) -> None:
        super().__init__(prefix, "points", points.Point, points.PointsHeader, points.points)


class CirSubscriber(Subscriber[cir.Cirs]):
    """`<prefix>/cir` (`[outputs.cir]`): `Cirs(header, data)`, complex64 of shape
    (pairs, n_range)."""

    def __init__(self, prefix: str = DEFAULT_PREFIX) -> None:
        super().__init__(
            prefix,
            "cir",
            ctypes.c_float,
            cir.CirHeader,
            lambda header, payload: cir.cirs(header, payload.view(np.float32)),
        )


class WindowSubscriber(Subscriber[window.Window]):
    """`<prefix>/window` (`[outputs.window]`), one per keyframe period: `Window(header, data,
    relative_matrices)`, data of shape (frames, *dims)."""

    def __init__(self, prefix: str = DEFAULT_PREFIX) -> None:
        super().__init__(
            prefix,
            "window",
            ctypes.c_float,
            window.WindowHeader,
            lambda header, payload: window.window(header, payload.view(np.float32)),
        )


class SceneSubscriber(Subscriber[scene.Scene]):
    """`<prefix>/scene` (`[outputs.scene]`), one per keyframe window: the window fused into its
    newest keyframe's sensor frame, `Scene(header, level_db, occupied, observing, agreeing,
    depth_m)`."""

    def __init__(self, prefix: str = DEFAULT_PREFIX) -> None:
        super().__init__(
            prefix,
            "scene",
            ctypes.c_float,
            scene.SceneHeader,
            lambda header, payload: scene.scene(header, payload.view(np.float32)),
        )
