"""End to end: `rascene viz` serving the real rascened in simulation mode (one point target),
read by a client of the Foxglove WebSocket protocol written here from its specification
(foxglove/ws-protocol, subprotocol `foxglove.sdk.v1`) on the `websockets` package, each channel
decoded with the official Foxglove schemas (`foxglove_schemas_protobuf`), not with Rascene code.

Runs only when RASCENED_BIN names the daemon binary (the `rascene` CLI beside it).
"""

import contextlib
import json
import math
import os
import select
import signal
import struct
import subprocess
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
from test_live_daemon import point_position_m
from test_recording import RecordedDaemon

from rascene import RadioFrameSubscriber, ServiceUnavailableError

DAEMON_BIN = os.environ.get("RASCENED_BIN")
pytestmark = pytest.mark.skipif(
    not DAEMON_BIN, reason="RASCENED_BIN is not set (path of a built rascened binary)"
)

TARGET_RANGE_M, TARGET_AZIMUTH_DEG, TARGET_ELEVATION_DEG = 3.0, 20.0, 10.0
MIN_RANGE_M = 1.0
# Detections are interpolated between cells; cells and voxels are on their grids.
DETECTION_TOLERANCE_M = 0.25
CELL_TOLERANCE_M = 0.3
VOXEL_TOLERANCE_M = 0.3
MESSAGES_WANTED = 5
START_TIMEOUT_S = 30.0
COLLECT_TIMEOUT_S = 60.0
SUBPROTOCOL = "foxglove.sdk.v1"
# Binary server message opcodes (ws-protocol, spec v1).
OP_MESSAGE_DATA = 0x01


def topics(prefix: str) -> dict[str, tuple[str, str, str]]:
    """Topic -> (message encoding, schema name, schema encoding), as the view advertises them."""
    protobuf = "protobuf"
    return {
        f"{prefix}/foxglove/detections": (protobuf, "foxglove.PointCloud", protobuf),
        f"{prefix}/foxglove/cells": (protobuf, "foxglove.PointCloud", protobuf),
        f"{prefix}/foxglove/range_azimuth": (protobuf, "foxglove.RawImage", protobuf),
        f"{prefix}/foxglove/voxel_grid": (protobuf, "foxglove.VoxelGrid", protobuf),
        f"{prefix}/foxglove/pose": (protobuf, "foxglove.FrameTransform", protobuf),
        f"{prefix}/foxglove/status": ("json", "rascene.DaemonStatus", "jsonschema"),
    }


class FoxgloveClient:
    """The client side of the Foxglove WebSocket protocol: advertised channels, subscriptions,
    message data frames."""

    def __init__(self, url: str) -> None:
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(
            connect(url, subprotocols=[Subprotocol(SUBPROTOCOL)], max_size=None, open_timeout=10)
        )
        assert self.ws.subprotocol == SUBPROTOCOL
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}
        self.subscriptions: dict[int, str] = {}
        self._pending: list[tuple[str, int, bytes]] = []

    def close(self) -> None:
        self._stack.close()

    def _handle(self, message: str | bytes) -> tuple[str, int, bytes] | None:
        if isinstance(message, bytes):
            assert message[0] == OP_MESSAGE_DATA, f"unexpected binary opcode {message[0]:#x}"
            subscription, log_time = struct.unpack_from("<IQ", message, 1)
            return self.subscriptions[subscription], log_time, message[13:]
        op = json.loads(message)
        if op["op"] == "serverInfo":
            self.server_info = op
        elif op["op"] == "advertise":
            for channel in op["channels"]:
                self.channels[channel["topic"]] = channel
        elif op["op"] == "unadvertise":
            ids = set(op["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in ids}
        return None

    def wait_for_channels(self, wanted: set[str], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not wanted <= set(self.channels):
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"not advertised: {sorted(wanted - set(self.channels))}"
            data = self._handle(self.ws.recv(timeout=remaining))
            if data is not None:
                self._pending.append(data)

    def subscribe(self, wanted: list[str]) -> None:
        subscriptions = []
        for topic in wanted:
            subscription = len(self.subscriptions) + 1
            self.subscriptions[subscription] = topic
            subscriptions.append({"id": subscription, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def messages(self, timeout_s: float) -> Iterator[tuple[str, int, bytes, float]]:
        """(topic, log time ns, payload, receipt time ns) until the timeout."""
        deadline = time.monotonic() + timeout_s
        while self._pending:
            topic, log_time, payload = self._pending.pop(0)
            yield topic, log_time, payload, time.time_ns()
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                data = self._handle(self.ws.recv(timeout=remaining))
            except TimeoutError:
                return
            if data is not None:
                yield (*data, time.time_ns())


@dataclass
class Collected:
    """Each channel's messages as received: (log time ns, payload, receipt time ns)."""

    by_topic: dict[str, list[tuple[int, bytes, int]]] = field(default_factory=dict)

    def count(self, topic: str) -> int:
        return len(self.by_topic.get(topic, []))


def collect(client: FoxgloveClient, wanted: list[str], since_ns: int = 0) -> Collected:
    """Until each topic in `wanted` has MESSAGES_WANTED messages logged after `since_ns`."""
    collected = Collected()
    for topic, log_time, payload, received in client.messages(COLLECT_TIMEOUT_S):
        if log_time > since_ns:
            collected.by_topic.setdefault(topic, []).append((log_time, payload, received))
        if all(collected.count(t) >= MESSAGES_WANTED for t in wanted):
            return collected
    counts = {t: collected.count(t) for t in wanted}
    pytest.fail(f"within {COLLECT_TIMEOUT_S} s, messages per channel: {counts}")


def point_fields(cloud: Any) -> dict[str, npt.NDArray[np.float32]]:
    """The float32 fields of a `foxglove.PointCloud`, by name."""
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField

    count = len(cloud.data) // cloud.point_stride
    columns = {}
    for f in cloud.fields:
        assert f.type == PackedElementField.FLOAT32, f"{f.name}: type {f.type}"
        dtype = np.dtype({"names": ["v"], "formats": ["<f4"], "offsets": [f.offset],
                          "itemsize": cloud.point_stride})  # fmt: skip
        columns[f.name] = np.frombuffer(cloud.data, dtype=dtype, count=count)["v"].copy()
    return columns


def target_m() -> npt.NDArray[np.float64]:
    return np.array(point_position_m(TARGET_RANGE_M, TARGET_AZIMUTH_DEG, TARGET_ELEVATION_DEG))


class Viz:
    """`rascene viz --listen 127.0.0.1:0 --page 127.0.0.1:0` and the addresses it serves on."""

    def __init__(self, prefix: str, log_dir: Path) -> None:
        assert DAEMON_BIN is not None
        cli = Path(DAEMON_BIN).with_name("rascene")
        if not cli.is_file():
            pytest.fail(f"no rascene CLI next to RASCENED_BIN: {cli}")
        self._stderr_path = log_dir / "viz.stderr"
        with open(self._stderr_path, "wb") as stderr:
            self.process = subprocess.Popen(
                [str(cli), "--prefix", prefix, "viz", "--listen", "127.0.0.1:0",
                 "--page", "127.0.0.1:0"],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=stderr,
            )  # fmt: skip
        page = self._line()
        assert page.startswith("rascene viz: page on http://127.0.0.1:"), page
        self.page_url = page.split(" on ", 1)[1].strip()
        serving = self._line()
        assert serving.startswith(f"rascene viz: serving {prefix} on ws://127.0.0.1:"), serving
        self.url = serving.split(" on ", 1)[1].strip()

    def _line(self) -> str:
        """The next line of its stdout, within START_TIMEOUT_S."""
        assert self.process.stdout is not None
        deadline = time.monotonic() + START_TIMEOUT_S
        line = b""
        while not line.endswith(b"\n"):
            remaining = deadline - time.monotonic()
            readable, _, _ = select.select([self.process.stdout], [], [], max(remaining, 0))
            if not readable:
                self.fail(f"no 'serving' line within {START_TIMEOUT_S} s")
            chunk = os.read(self.process.stdout.fileno(), 1)
            if not chunk:
                self.fail("rascene viz exited before serving")
            line += chunk
        return line.decode()

    def fail(self, what: str) -> None:
        pytest.fail(f"{what}; viz stderr:\n{self._stderr_path.read_text(errors='replace')[-3000:]}")

    def stop(self) -> str:
        """SIGINT, as Ctrl-C; returns what it printed last."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                out, _ = self.process.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                self.process.kill()
                out, _ = self.process.communicate()
                self.fail("rascene viz did not stop within 20 s of SIGINT")
            return out.decode(errors="replace")
        return ""


def start_daemon(directory: Path, prefix: str) -> RecordedDaemon:
    x, y, z = (float(v) for v in target_m())
    scene = directory / "scene.toml"
    scene.write_text(f"[[point]]\nposition_m = [{x!r}, {y!r}, {z!r}]\nrcs_dbsm = 10.0\n")
    config = directory / "rascened.toml"
    config.write_text("[payload]\nenabled = false\n")
    return RecordedDaemon(scene, config, prefix, directory)


def radio_frame_axes(daemon: RecordedDaemon, prefix: str) -> Any:
    """One radio frame of the daemon through the Python subscriber: the grid's axes."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while True:
        try:
            with RadioFrameSubscriber(prefix) as subscriber:
                return next(iter(subscriber.frames(timeout_s=START_TIMEOUT_S)))
        except ServiceUnavailableError:
            if daemon.has_exited() or time.monotonic() > deadline:
                daemon.fail("no radio frame service")
            time.sleep(0.05)


@dataclass
class Served:
    prefix: str
    directory: Path
    viz: Viz
    client: FoxgloveClient
    daemon: RecordedDaemon
    collected: Collected
    frame: Any


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    directory = tmp_path_factory.mktemp("viz")
    prefix = f"rascene-viz-{os.getpid()}-{uuid.uuid4().hex[:12]}"
    # The view first: it serves before the daemon exists and attaches its services when they
    # appear.
    viz = Viz(prefix, directory)
    daemons = [start_daemon(directory, prefix)]
    client = None
    try:
        client = FoxgloveClient(viz.url)
        client.wait_for_channels(set(topics(prefix)), START_TIMEOUT_S)
        client.subscribe(list(topics(prefix)))
        frame = radio_frame_axes(daemons[0], prefix)
        # The simulated daemon has no pose source: its frames carry none, the pose channel is
        # advertised and stays quiet.
        wanted = [t for t in topics(prefix) if not t.endswith("/pose")]
        collected = collect(client, wanted)
        served = Served(prefix, directory, viz, client, daemons[0], collected, frame)
        yield served
        daemons.append(served.daemon)
    finally:
        if client is not None:
            client.close()
        viz.stop()
        for daemon in daemons:
            daemon.stop()


def test_every_channel_is_advertised_with_its_official_schema(served: Served) -> None:
    from google.protobuf import descriptor_pb2

    advertised = {
        topic: (c["encoding"], c["schemaName"], c["schemaEncoding"])
        for topic, c in served.client.channels.items()
    }
    assert advertised == topics(served.prefix)
    for topic, channel in served.client.channels.items():
        if channel["encoding"] == "protobuf":
            # The schema is a FileDescriptorSet naming the message it advertises.
            import base64

            files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
            names = {f"{f.package}.{m.name}" for f in files.file for m in f.message_type}
            assert channel["schemaName"] in names, topic
    status_schema = json.loads(served.client.channels[f"{served.prefix}/foxglove/status"]["schema"])
    assert status_schema["type"] == "object"
    assert {"frames_per_s", "latency_p50_ms", "sequence"} <= set(status_schema["properties"])


def test_detections_show_the_target_where_it_is(served: Served) -> None:
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    for _, payload, _ in served.collected.by_topic[f"{served.prefix}/foxglove/detections"]:
        cloud = PointCloud.FromString(payload)
        assert cloud.frame_id == "rascene_sensor"
        columns = point_fields(cloud)
        assert set(columns) == {
            "x", "y", "z", "intensity_db", "range_m", "azimuth_deg", "elevation_deg"
        }  # fmt: skip
        xyz = np.stack([columns["x"], columns["y"], columns["z"]], axis=1)
        strongest = int(np.argmax(columns["intensity_db"]))
        error_m = float(np.linalg.norm(xyz[strongest] - target_m()))
        assert error_m < DETECTION_TOLERANCE_M, f"strongest detection at {xyz[strongest]}"
        assert abs(columns["range_m"][strongest] - TARGET_RANGE_M) < DETECTION_TOLERANCE_M
        assert abs(columns["azimuth_deg"][strongest] - TARGET_AZIMUTH_DEG) < 3.0


def test_the_strongest_cells_are_at_the_target(served: Served) -> None:
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    for _, payload, _ in served.collected.by_topic[f"{served.prefix}/foxglove/cells"]:
        columns = point_fields(PointCloud.FromString(payload))
        xyz = np.stack([columns["x"], columns["y"], columns["z"]], axis=1)
        strongest = int(np.argmax(columns["intensity"]))
        error_m = float(np.linalg.norm(xyz[strongest] - target_m()))
        assert error_m < CELL_TOLERANCE_M, f"strongest cell at {xyz[strongest]}"
        # 10 dBsm at 3 m stands far above the noise floor.
        assert columns["intensity"][strongest] > 20.0


VIRIDIS_TOP = np.array([253, 231, 37])


def luminance(rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
    """Viridis, the picture's scale, rises monotonically in luminance."""
    return rgb.astype(np.float64) @ np.array([0.299, 0.587, 0.114])


def test_range_azimuth_picture_has_the_target_at_its_range_row_and_azimuth_column(
    served: Served,
) -> None:
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    axes = served.frame.axes()
    ranges_m, azimuths_deg = axes["range_m"], axes["azimuth_deg"]
    n_range, n_azimuth = len(ranges_m), len(azimuths_deg)
    target_r = int(np.argmin(np.abs(ranges_m - TARGET_RANGE_M)))
    target_a = int(np.argmin(np.abs(azimuths_deg - TARGET_AZIMUTH_DEG)))
    for _, payload, _ in served.collected.by_topic[f"{served.prefix}/foxglove/range_azimuth"]:
        image = RawImage.FromString(payload)
        assert (image.encoding, image.width, image.height) == ("rgb8", n_azimuth, n_range)
        assert image.step == 3 * n_azimuth and len(image.data) == image.step * image.height
        pixels = np.frombuffer(image.data, np.uint8).reshape(n_range, n_azimuth, 3)
        # Row 0 is the farthest range: beyond the near range, the rows above MIN_RANGE_M.
        rows_beyond = n_range - int(np.searchsorted(ranges_m, MIN_RANGE_M))
        light = luminance(pixels[:rows_beyond])
        row, column = np.unravel_index(int(np.argmax(light)), light.shape)
        r = n_range - 1 - row
        assert abs(r - target_r) <= 1, f"row {row}: range {ranges_m[r]}"
        assert abs(column - target_a) <= 1, f"column {column}: azimuth {azimuths_deg[column]}"
        # The colour scale's top is the target: the brightest pixel is viridis' yellow end.
        assert np.abs(pixels[row, column].astype(int) - VIRIDIS_TOP).max() <= 2, pixels[row, column]


def test_voxel_grid_shows_only_what_stands_out_and_the_target_in_it(served: Served) -> None:
    from foxglove_schemas_protobuf.VoxelGrid_pb2 import VoxelGrid

    for _, payload, _ in served.collected.by_topic[f"{served.prefix}/foxglove/voxel_grid"]:
        grid = VoxelGrid.FromString(payload)
        assert grid.frame_id == "rascene_sensor"
        names = {f.name: f.offset for f in grid.fields}
        assert names == {"intensity_db": 0, "red": 4, "green": 5, "blue": 6, "alpha": 7}
        n_x, n_y = grid.column_count, grid.row_count
        n_z = len(grid.data) // grid.slice_stride
        assert grid.row_stride == n_x * grid.cell_stride
        assert grid.slice_stride == n_y * grid.row_stride
        cells = np.frombuffer(grid.data, np.uint8).reshape(n_z, n_y, n_x, grid.cell_stride)
        db = cells[..., 0:4].copy().view("<f4")[..., 0]
        alpha = cells[..., 7]
        # Drawn exactly where the level is 15 dB (the default) over the median.
        assert np.array_equal(alpha == 255, db >= 15.0)
        assert np.all((alpha == 0) | (alpha == 255))
        assert 0 < np.count_nonzero(alpha) < 0.05 * alpha.size
        origin = np.array([grid.pose.position.x, grid.pose.position.y, grid.pose.position.z])
        size = np.array([grid.cell_size.x, grid.cell_size.y, grid.cell_size.z])
        iz, iy, ix = np.indices(db.shape)
        centres = origin + (np.stack([ix, iy, iz], axis=-1) + 0.5) * size
        beyond = np.linalg.norm(centres, axis=-1) >= MIN_RANGE_M
        strongest = np.unravel_index(int(np.argmax(np.where(beyond, db, -np.inf))), db.shape)
        error_m = float(np.linalg.norm(centres[strongest] - target_m()))
        assert error_m < VOXEL_TOLERANCE_M, f"strongest voxel at {centres[strongest]}"


def test_status_is_json_with_the_daemon_figures(served: Served) -> None:
    messages = served.collected.by_topic[f"{served.prefix}/foxglove/status"]
    schema = json.loads(served.client.channels[f"{served.prefix}/foxglove/status"]["schema"])
    sequences = []
    for log_time, payload, _ in messages:
        status = json.loads(payload)
        assert set(status) == set(schema["properties"])
        assert status["sys_timestamp_ns"] == log_time
        sequences.append(status["sequence"])
    assert sequences == sorted(sequences) and len(set(sequences)) == len(sequences)
    # The simulated board runs at 10 frames/s on its own clock.
    assert 8.0 <= json.loads(messages[-1][1])["frames_per_s"] <= 12.0


def test_the_view_goes_on_when_the_daemon_restarts(served: Served) -> None:
    served.daemon.interrupt()
    restarted_ns = time.time_ns()
    served.daemon = start_daemon(served.directory, served.prefix)
    wanted = [f"{served.prefix}/foxglove/detections", f"{served.prefix}/foxglove/voxel_grid"]
    after = collect(served.client, wanted, since_ns=restarted_ns)
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    _, payload, _ = after.by_topic[wanted[0]][-1]
    columns = point_fields(PointCloud.FromString(payload))
    strongest = int(np.argmax(columns["intensity_db"]))
    xyz = np.array([columns["x"][strongest], columns["y"][strongest], columns["z"][strongest]])
    assert float(np.linalg.norm(xyz - target_m())) < DETECTION_TOLERANCE_M
    assert served.viz.process.poll() is None


def test_stops_on_sigint_and_counts_what_it_served(served: Served) -> None:
    out = served.viz.stop()
    assert served.viz.process.returncode == 0, out
    last = out.strip().splitlines()[-1]
    assert last.startswith("rascene viz: ") and " radio frames in " in last, out
    frames = int(last.split()[2])
    assert frames >= MESSAGES_WANTED
    assert math.isfinite(float(last.split(" in ")[1].split()[0]))
