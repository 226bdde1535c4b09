"""End to end: every per-frame output of the real rascened in simulation mode through the one
subscriber API (`frames()`), each sample shaped and labelled by its axes.

Runs only when RASCENED_BIN names the daemon binary.
"""

import os
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_live_daemon import point_position_m

from rascene import (
    SIMULATED,
    CirSubscriber,
    PointsSubscriber,
    RadioFrameSubscriber,
    SceneSubscriber,
    ServiceUnavailableError,
    Subscriber,
    VoxelGridSubscriber,
    WindowSubscriber,
)
from rascene.window import CONTENT_VOXEL_GRID

DAEMON_BIN = os.environ.get("RASCENED_BIN")
pytestmark = pytest.mark.skipif(
    not DAEMON_BIN, reason="RASCENED_BIN is not set (path of a built rascened binary)"
)

FRAMES_REQUESTED = 40
# Subscribers connect while the daemon starts: its first frames may be gone.
FRAMES_REQUIRED = 10
WINDOW_FRAMES = 3
WINDOW_PERIOD_S = 0.5
TARGET_RANGE_M, TARGET_AZIMUTH_DEG, TARGET_ELEVATION_DEG = 3.0, 20.0, 10.0
MIN_RANGE_M = 1.0
SERVICE_APPEAR_TIMEOUT_S = 30.0
RUN_TIMEOUT_S = 120.0


def target_m() -> np.ndarray:
    return np.array(point_position_m(TARGET_RANGE_M, TARGET_AZIMUTH_DEG, TARGET_ELEVATION_DEG))


def start_daemon(directory: Path, prefix: str) -> subprocess.Popen[bytes]:
    assert DAEMON_BIN is not None
    x, y, z = (float(v) for v in target_m())
    scene = directory / "scene.toml"
    scene.write_text(f"[[point]]\nposition_m = [{x!r}, {y!r}, {z!r}]\nrcs_dbsm = 10.0\n")
    config = directory / "rascened.toml"
    config.write_text(
        "[outputs.cir]\nenabled = true\n"
        f"[outputs.window]\nenabled = true\nframes = {WINDOW_FRAMES}\nperiod_s = {WINDOW_PERIOD_S}\n"
    )
    with open(directory / "rascened.log", "wb") as log:
        return subprocess.Popen(
            [DAEMON_BIN, "--sim", "--scene", str(scene), "--config", str(config)]
            + ["--frames", str(FRAMES_REQUESTED), "--service-prefix", prefix],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
        )


def open_when_created(daemon: subprocess.Popen[bytes], make: Any) -> Any:
    deadline = time.monotonic() + SERVICE_APPEAR_TIMEOUT_S
    while True:
        try:
            return make()
        except ServiceUnavailableError as error:
            reason = str(error)
        assert daemon.poll() is None, f"rascened exited before its services opened ({reason})"
        assert time.monotonic() < deadline, f"no service within the timeout: {reason}"
        time.sleep(0.01)


def collect(daemon: subprocess.Popen[bytes], subscribers: dict[str, Subscriber[Any]]) -> dict:
    """Every sample of every subscriber until the daemon has exited, per output."""
    received: dict[str, list[Any]] = {name: [] for name in subscribers}
    deadline = time.monotonic() + RUN_TIMEOUT_S

    def drain() -> None:
        for name, subscriber in subscribers.items():
            while (sample := subscriber.try_receive()) is not None:
                received[name].append(sample)

    while daemon.poll() is None:
        assert time.monotonic() < deadline, f"rascened still running after {RUN_TIMEOUT_S} s"
        drain()
        time.sleep(0.02)
    drain()
    return received


@pytest.fixture(scope="module")
def outputs(tmp_path_factory: pytest.TempPathFactory) -> dict:
    directory = tmp_path_factory.mktemp("live-outputs")
    prefix = f"rascene-test-{os.getpid()}-outputs"
    daemon = start_daemon(directory, prefix)
    try:
        subscribers = {
            "radio_frame": open_when_created(daemon, lambda: RadioFrameSubscriber(prefix)),
            "voxel_grid": open_when_created(daemon, lambda: VoxelGridSubscriber(prefix)),
            "points": open_when_created(daemon, lambda: PointsSubscriber(prefix)),
            "cir": open_when_created(daemon, lambda: CirSubscriber(prefix)),
            "window": open_when_created(daemon, lambda: WindowSubscriber(prefix)),
            "scene": open_when_created(daemon, lambda: SceneSubscriber(prefix)),
        }
        received = collect(daemon, subscribers)
        for subscriber in subscribers.values():
            subscriber.close()
    finally:
        if daemon.poll() is None:
            daemon.kill()
        daemon.wait()
    log = (directory / "rascened.log").read_text(errors="replace")[-3000:]
    assert daemon.returncode == 0, log
    for name in ("radio_frame", "voxel_grid", "points", "cir"):
        assert len(received[name]) >= FRAMES_REQUIRED, f"{len(received[name])} {name}: {log}"
    return received


def test_every_output_is_stamped_by_its_radio_frame(outputs: dict) -> None:
    frames = {frame.header.sequence: frame.header for frame in outputs["radio_frame"]}
    for name in ("voxel_grid", "points", "cir"):
        for sample in outputs[name]:
            header = sample.header
            assert header.flags & SIMULATED, f"{name} {header.sequence}"
            if header.sequence in frames:
                frame = frames[header.sequence]
                assert (header.hw_timestamp_ns, header.flags) == (
                    frame.hw_timestamp_ns,
                    frame.flags,
                ), f"{name} {header.sequence}: its stamp is not its radio frame's"


def test_the_strongest_voxel_holds_the_target(outputs: dict) -> None:
    for grid in outputs["voxel_grid"]:
        assert grid.data.shape == (64, 64, 32) and grid.data.dtype == np.float32
        assert grid.data.flags.owndata and grid.data.flags.writeable
        axes = grid.axes()
        assert list(axes) == list(grid.AXES) == ["x_m", "y_m", "z_m"]
        # Beyond the Tx->Rx leakage at the array.
        x, y, z = np.meshgrid(axes["x_m"], axes["y_m"], axes["z_m"], indexing="ij")
        beyond = np.where(np.sqrt(x**2 + y**2 + z**2) >= MIN_RANGE_M, grid.data, 0.0)
        ix, iy, iz = np.unravel_index(int(np.argmax(beyond)), grid.data.shape)
        peak = np.array([axes["x_m"][ix], axes["y_m"][iy], axes["z_m"][iz]])
        # Within a range cell and a fraction of the beam of the target (voxels are 0.12 m).
        assert np.all(np.abs(peak - target_m()) <= 0.25), (grid.header.sequence, peak, target_m())


def test_a_detection_sits_at_the_target(outputs: dict) -> None:
    for cloud in outputs["points"]:
        assert cloud.points.shape == (cloud.header.number_of_elements,)
        xyz = cloud.xyz_m()
        assert xyz.shape == (cloud.header.number_of_elements, 3)
        beyond = xyz[cloud.points["range_m"] >= MIN_RANGE_M]
        assert len(beyond) >= 1, f"frame {cloud.header.sequence}: no detection beyond 1 m"
        nearest = np.min(np.linalg.norm(beyond - target_m(), axis=1))
        assert nearest <= 0.25, f"frame {cloud.header.sequence}: nearest detection {nearest:.2f} m"


def test_every_pair_s_cir_peaks_at_the_target_range(outputs: dict) -> None:
    for cirs in outputs["cir"]:
        pairs, n_range = cirs.data.shape
        assert (pairs, cirs.data.dtype) == (256, np.complex64)
        assert cirs.by_element().shape == (16, 16, n_range)
        range_m = cirs.axes()["range_m"]
        power = np.abs(cirs.data) ** 2
        power[:, range_m < MIN_RANGE_M] = 0.0
        peaks = range_m[np.argmax(power, axis=1)]
        step = cirs.header.range_step_m
        # The two-way path differs by at most the array's extent between pairs: well within
        # a range cell at 3 m.
        assert np.all(np.abs(peaks - TARGET_RANGE_M) <= step), (cirs.header.sequence, peaks)


def test_a_window_holds_the_keyframes_voxel_grids_and_their_relative_poses(outputs: dict) -> None:
    windows = outputs["window"]
    # 40 frames at 10/s: a keyframe every 0.5 s, about 8 windows, the last ones full.
    assert len(windows) >= 3, f"{len(windows)} windows"
    grids = {grid.header.sequence: grid.data for grid in outputs["voxel_grid"]}
    assert any(w.header.frames == WINDOW_FRAMES for w in windows)
    for w in windows:
        frames = w.header.frames
        assert w.header.content == CONTENT_VOXEL_GRID
        assert w.data.shape == (frames, 64, 64, 32)
        assert list(w.axes()) == list(w.axis_names) == ["keyframe", "x_m", "y_m", "z_m"]
        np.testing.assert_allclose(w.axes()["x_m"][:2], [-3.78, -3.66], atol=1e-6)
        # The sensor stands still: every T_r<-i is the identity.
        assert w.relative_matrices.shape == (frames, 4, 4)
        np.testing.assert_allclose(w.relative_matrices, np.broadcast_to(np.eye(4), (frames, 4, 4)))
        # Each keyframe is that frame's voxel grid, value for value.
        for slot, values in zip(w.header.used_slots(), w.data):
            if slot.sequence in grids:
                np.testing.assert_array_equal(values, grids[slot.sequence])


def test_a_scene_is_fused_from_each_window_with_the_target_occupied_at_its_range(
    outputs: dict,
) -> None:
    windows = {w.header.sequence: w for w in outputs["window"]}
    scenes = outputs["scene"]
    assert len(scenes) >= 3, f"{len(scenes)} scenes"
    target = target_m()
    for s in scenes:
        h = s.header
        # Fused from the window of the same reference keyframe, every keyframe of it.
        assert h.sequence in windows, f"scene {h.sequence}: no window of that keyframe"
        assert h.window_frames == windows[h.sequence].header.frames
        assert h.frames == h.window_frames and h.fused_slots == (1 << h.frames) - 1
        assert s.level_db.shape == s.occupied.shape == (64, 64, 32)
        assert s.depth_m.shape == (61, 121)
        assert int(s.occupied.sum()) == h.occupied_voxels > 0
        assert s.observing.max() == h.frames
        # The strongest fused voxel is the target's (3 m, 20 deg, 10 deg), within a voxel and a half.
        x, y, z = s.voxel_centres()
        i, j, k = np.unravel_index(np.argmax(s.level_db), s.level_db.shape)
        strongest = np.array([x[i], y[j], z[k]])
        assert np.linalg.norm(strongest - target) < 0.2, f"scene {h.sequence}: {strongest}"
        assert s.occupied[i, j, k] and s.agreeing[i, j, k] == h.frames
        # Its ray of the depth map reads its range.
        azimuth, elevation = s.ray_angles_deg()
        a = int(np.argmin(np.abs(azimuth - TARGET_AZIMUTH_DEG)))
        e = int(np.argmin(np.abs(elevation - TARGET_ELEVATION_DEG)))
        assert abs(s.depth_m[e, a] - TARGET_RANGE_M) < 0.2, f"depth {s.depth_m[e, a]} m"
        # Every occupied voxel lies on the target's range shell (the array blurs it in angle).
        ranges = np.linalg.norm(s.occupied_points(), axis=1)
        assert np.all(np.abs(ranges - TARGET_RANGE_M) < 0.6)
