"""The daemon's outputs from the Zenoh tunnel (README "Consume on another host") with a plain
`eclipse-zenoh` session: no iceoryx2 on this host, no tunnel process of its own.

The tunnel (`iox2-link-tunnel-zenoh` 0.10) relays each sample of a bridged service as its
header's bytes followed by its payload's, nothing added, on the key
`iox2/v1/channel/<service hash>/<type fingerprint>`; the header's magic says which output it
is, so `decode` gives the same typed samples as the iceoryx2 subscribers::

    with TunnelSubscriber("tcp/192.0.2.10:7447") as tunnel:
        for sample in tunnel.samples(timeout_s=5.0):
            if isinstance(sample, RadioFrame):
                ...

Every bridged service of the device arrives on the one key space: one device, one prefix. Needs
`pip install eclipse-zenoh==1.10.2` (the tunnel's zenoh), `rascene[zenoh]`.
"""

import ctypes
import time
from collections.abc import Callable, Iterator
from types import TracebackType
from typing import Any, Self

import numpy as np
import numpy.typing as npt

from . import points, scene, status, voxel_grid, window
from .radio_frame import MAGIC as RADIO_FRAME_MAGIC
from .radio_frame import RadioFrameHeader
from .subscriber import _radio_frame

# The tunnel's data keys (iceoryx2-link-tunnel-zenoh 0.10, `iox2/v1/channel/...`).
CHANNEL_KEYS = "iox2/v1/channel/**"

Decoder = tuple[type[ctypes.Structure], Callable[[Any, npt.NDArray[np.uint8]], Any] | None]

DECODERS: dict[int, Decoder] = {
    RADIO_FRAME_MAGIC: (RadioFrameHeader, _radio_frame),
    voxel_grid.MAGIC: (
        voxel_grid.VoxelGridHeader,
        lambda h, p: voxel_grid.voxel_grid(h, p.view(np.float32)),
    ),
    points.MAGIC: (points.PointsHeader, points.points),
    window.MAGIC: (window.WindowHeader, lambda h, p: window.window(h, p.view(np.float32))),
    scene.MAGIC: (scene.SceneHeader, lambda h, p: scene.scene(h, p.view(np.float32))),
    # The status is its header (no payload).
    status.MAGIC: (status.DaemonStatus, None),
}


def decode(data: bytes) -> Any:
    """One relayed sample as the iceoryx2 subscriber of its output gives it (`RadioFrame`,
    `VoxelGrid`, `Points`, `Window`, `Scene`, or `DaemonStatus`); `ValueError` for bytes that are not one
    of the daemon's outputs or break its contract."""
    if len(data) < 4:
        raise ValueError(f"{len(data)} bytes: not a sample")
    magic = int.from_bytes(data[:4], "little")
    if magic not in DECODERS:
        raise ValueError(f"magic {magic:#010x}: not one of the daemon's outputs")
    header_type, decode_payload = DECODERS[magic]
    size = ctypes.sizeof(header_type)
    if len(data) < size:
        raise ValueError(f"{header_type.__name__}: {len(data)} bytes, fewer than its {size}")
    header = header_type.from_buffer_copy(data[:size])
    if decode_payload is None:
        return header
    payload = np.frombuffer(data, dtype=np.uint8, offset=size)
    decoded = decode_payload(header, payload)
    # Copies owning their memory, as the iceoryx2 subscribers give them.
    return type(decoded)(*(v.copy() if isinstance(v, np.ndarray) else v for v in decoded))


def _config(connect: str) -> Any:
    import json

    import zenoh

    # Only the named endpoint: no scouting (zenoh's defaults would join any peer on the LAN).
    return zenoh.Config.from_json5(
        json.dumps({
            "mode": "client",
            "connect": {"endpoints": [connect]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        })
    )  # fmt: skip


class TunnelSubscriber:
    """A zenoh session connected to the device's tunnel endpoint (`tcp/HOST:7447`, or `tls/...`
    with a configuration of your own through `config`), subscribed to the relayed samples."""

    def __init__(self, connect: str | None = None, config: Any = None) -> None:
        import zenoh

        if (connect is None) == (config is None):
            raise ValueError("give either connect (an endpoint) or config (a zenoh.Config)")
        self._session = zenoh.open(config if config is not None else _config(connect))
        self._subscriber = self._session.declare_subscriber(CHANNEL_KEYS)
        self.refused = 0

    def try_receive(self) -> Any | None:
        """The next relayed sample, decoded, or None when none is waiting. Bytes that are not
        one of the daemon's outputs are counted in `refused` and passed over."""
        while (sample := self._subscriber.try_recv()) is not None:
            try:
                return decode(sample.payload.to_bytes())
            except ValueError:
                self.refused += 1
        return None

    def samples(self, timeout_s: float | None = None) -> Iterator[Any]:
        """Samples as they come; `TimeoutError` after `timeout_s` without one."""
        last = time.monotonic()
        while True:
            sample = self.try_receive()
            if sample is not None:
                last = time.monotonic()
                yield sample
                continue
            if timeout_s is not None and time.monotonic() - last > timeout_s:
                raise TimeoutError(f"no sample from the tunnel within {timeout_s} s")
            time.sleep(0.001)

    def close(self) -> None:
        self._subscriber.undeclare()
        self._session.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
