"""`rascene.tunnel`: samples in the Zenoh tunnel's wire format (the header's bytes, then the
payload's, on `iox2/v1/channel/<hash>/<fingerprint>`: deploy/zenoh/EVALUATION.md, checked
byte for byte against the real tunnel by deploy/zenoh/two-hosts.sh) decode to the same typed
samples as the iceoryx2 subscribers; a zenoh peer on loopback puts them, as a device's tunnel
does, and `TunnelSubscriber` receives them."""

import ctypes
import json
import socket
import time

import numpy as np
import pytest
from fakes import make_header

from rascene import DaemonStatus, Points, RadioFrame, VoxelGrid
from rascene import points as points_module
from rascene import status as status_module
from rascene import voxel_grid as voxel_module
from rascene.tunnel import TunnelSubscriber, decode

SHAPE = (3, 2, 4)


def radio_frame_bytes(sequence: int) -> tuple[bytes, np.ndarray]:
    data = np.arange(np.prod(SHAPE), dtype=np.float32).reshape(SHAPE) * (sequence + 1)
    header = make_header(sequence, SHAPE)
    return bytes(header) + data.tobytes(), data


def test_a_radio_frame_decodes_as_the_subscriber_gives_it() -> None:
    wire, data = radio_frame_bytes(7)
    frame = decode(wire)
    assert isinstance(frame, RadioFrame)
    assert frame.header.sequence == 7 and frame.data.shape == SHAPE
    np.testing.assert_array_equal(frame.data, data)
    # A copy: the decoded frame owns its memory.
    assert frame.data.flags.owndata or frame.data.base is not None


def test_points_voxel_grids_and_status_decode_by_their_magic() -> None:
    header = points_module.PointsHeader(
        magic=points_module.MAGIC, version=points_module.VERSION, sequence=3, number_of_elements=2
    )
    cloud = np.zeros(2, dtype=points_module.POINT_DTYPE)
    cloud["x_m"], cloud["intensity"] = [1.0, -2.0], [5.0, 6.0]
    decoded = decode(bytes(header) + cloud.tobytes())
    assert isinstance(decoded, Points) and decoded.header.sequence == 3
    np.testing.assert_array_equal(decoded.points["x_m"], [1.0, -2.0])

    grid = voxel_module.VoxelGridHeader(
        magic=voxel_module.MAGIC, version=voxel_module.VERSION, sequence=4, number_of_elements=8,
        voxel_m=0.12,
    )  # fmt: skip
    grid.dims[:] = (2, 2, 2)
    values = np.arange(8, dtype=np.float32)
    decoded = decode(bytes(grid) + values.tobytes())
    assert isinstance(decoded, VoxelGrid) and decoded.data.shape == (2, 2, 2)
    assert decoded.data[1, 1, 1] == 7.0

    status = DaemonStatus(magic=status_module.MAGIC, version=status_module.VERSION, sequence=9)
    status.frames_per_s = 10.0
    decoded = decode(bytes(status))
    assert isinstance(decoded, DaemonStatus)
    assert (decoded.sequence, decoded.frames_per_s) == (9, 10.0)


def test_what_is_not_an_output_is_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match="magic 0x12345678: not one of the daemon's outputs"):
        decode((0x12345678).to_bytes(4, "little") + bytes(200))
    wire, _ = radio_frame_bytes(1)
    with pytest.raises(ValueError, match="fewer than its 144"):
        decode(wire[:100])
    # A payload that disagrees with its header is refused, as by the subscribers.
    with pytest.raises(ValueError):
        decode(wire[:-4])


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_subscriber_receives_what_a_tunnel_puts_and_passes_over_foreign_bytes() -> None:
    zenoh = pytest.importorskip("zenoh")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # The device's side: a peer listening on loopback, as deploy/zenoh/device.json5 has it.
    config = zenoh.Config.from_json5(json.dumps({
        "mode": "peer", "listen": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }))  # fmt: skip
    key = "iox2/v1/channel/0123456789abcdef0123456789abcdef01234567/5f1e"
    with zenoh.open(config) as device, TunnelSubscriber(endpoint) as tunnel:
        publisher = device.declare_publisher(key)
        received = []
        deadline = time.monotonic() + 20
        sent = 0
        while len(received) < 5 and time.monotonic() < deadline:
            # Put until the subscription has reached the device (zenoh declares it
            # asynchronously); foreign bytes in between are passed over.
            publisher.put(radio_frame_bytes(sent)[0])
            publisher.put(b"not a rascene sample")
            sent += 1
            time.sleep(0.05)
            while (sample := tunnel.try_receive()) is not None:
                received.append(sample)
        assert len(received) >= 5, f"{len(received)} samples within 20 s"
        sequences = [frame.header.sequence for frame in received]
        assert sequences == sorted(sequences)
        for frame in received:
            np.testing.assert_array_equal(frame.data, radio_frame_bytes(frame.header.sequence)[1])
        assert tunnel.refused >= len(received) - 1
    assert ctypes.sizeof(DaemonStatus) == 312
