"""The ctypes pose and window structs must be byte-identical to the daemon's #[repr(C)] ones,
and a pose sent with `PosePublisher` arrives unchanged through the daemon's QoS."""

import ctypes
import math
import time

import iceoryx2 as iox2
import numpy as np
import pytest

from rascene import pose, scene, window
from rascene.pose import PosePublisher, StampedPose
from rascene.window import WindowHeader, WindowSlot, window_frames

POSE_OFFSETS = {
    "magic": 0,
    "version": 4,
    "sequence": 8,
    "timestamp_ns": 16,
    "flags": 24,
    "position_m": 32,
    "orientation_xyzw": 56,
}

SLOT_OFFSETS = {
    "sequence": 0,
    "hw_timestamp_ns": 8,
    "sys_timestamp_ns": 16,
    "flags": 24,
    "position_m": 32,
    "orientation_xyzw": 56,
    "relative_position_m": 88,
    "relative_orientation_xyzw": 112,
    "relative_matrix": 144,
    "relative_valid": 272,
    "reserved": 276,
}

WINDOW_OFFSETS = {
    "magic": 0,
    "version": 4,
    "sequence": 8,
    "hw_timestamp_ns": 16,
    "sys_timestamp_ns": 24,
    "flags": 32,
    "position_m": 40,
    "orientation_xyzw": 64,
    "dims": 96,
    "number_of_elements": 108,
    "elements_per_frame": 112,
    "content": 116,
    "frames": 120,
    "capacity": 124,
    "period_ns": 128,
    "axis_start": 136,
    "axis_step": 148,
    "slots": 160,
}


@pytest.mark.parametrize(
    ("struct", "size", "offsets"),
    [(StampedPose, 88, POSE_OFFSETS), (WindowSlot, 280, SLOT_OFFSETS), (WindowHeader, 4640, WINDOW_OFFSETS)],
)
def test_size_alignment_and_offsets(struct: type[ctypes.Structure], size: int, offsets: dict[str, int]) -> None:
    assert ctypes.sizeof(struct) == size
    assert ctypes.alignment(struct) == 8
    assert [field[0] for field in struct._fields_] == list(offsets)
    for field, offset in offsets.items():
        assert getattr(struct, field).offset == offset, field


def test_type_names_and_magics_match_rust_side() -> None:
    assert StampedPose.type_name() == "rascene::StampedPose"
    assert WindowHeader.type_name() == "rascene::WindowHeader"
    assert WindowSlot.type_name() == "rascene::WindowSlot"
    assert (pose.MAGIC, window.MAGIC) == (0x52415354, 0x52415357)
    assert (pose.SUBSCRIBER_MAX_BUFFER_SIZE, pose.MAX_SUBSCRIBERS, pose.MAX_PUBLISHERS) == (256, 8, 1)


def test_window_frames_and_relative_matrices() -> None:
    header = WindowHeader(magic=window.MAGIC, version=window.VERSION, frames=2, elements_per_frame=6)
    header.dims[:] = [1, 2, 3]
    header.slots[0].relative_matrix[:] = [1, 0, 0, 0.5, 0, 1, 0, -0.25, 0, 0, 1, 0, 0, 0, 0, 1]
    header.slots[1].relative_matrix[:] = np.eye(4).ravel().tolist()
    frames = window_frames(header, np.arange(12, dtype=np.float32))
    assert frames.shape == (2, 1, 2, 3)
    assert frames[1, 0, 1, 2] == 11.0
    matrices = header.relative_matrices()
    assert matrices.shape == (2, 4, 4)
    assert (matrices[0, 0, 3], matrices[0, 1, 3]) == (0.5, -0.25)
    with pytest.raises(ValueError, match="2 frames of 6"):
        window_frames(header, np.zeros(11, dtype=np.float32))


def test_a_published_pose_arrives_with_the_daemons_qos(prefix: str) -> None:
    with PosePublisher(prefix) as publisher:
        # The daemon's side: it opens (or would create) the same service with the same QoS.
        node = (
            iox2.NodeBuilder.new()
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        service = (
            node.service_builder(iox2.ServiceName.new(pose.pose_service_name(prefix)))
            .publish_subscribe(StampedPose)
            .enable_safe_overflow(True)
            .history_size(0)
            .subscriber_max_buffer_size(256)
            .max_subscribers(8)
            .max_publishers(1)
            .open_or_create()
        )
        subscriber = service.subscriber_builder().create()
        half = math.radians(30.0) / 2.0
        publisher.send(1_250_000_000, [1.0, -2.0, 0.5], [0.0, 0.0, math.sin(half), math.cos(half)])
        deadline = time.monotonic() + 5.0
        sample = subscriber.receive()
        while sample is None and time.monotonic() < deadline:
            time.sleep(0.01)
            sample = subscriber.receive()
        assert sample is not None
        received = StampedPose.from_buffer_copy(sample.payload().contents)
        sample.delete()
        subscriber.delete()
    assert (received.magic, received.version, received.timestamp_ns) == (pose.MAGIC, 1, 1_250_000_000)
    assert list(received.position_m) == [1.0, -2.0, 0.5]
    assert list(received.orientation_xyzw) == [0.0, 0.0, math.sin(half), math.cos(half)]


CIR_OFFSETS = {
    "magic": 0,
    "version": 4,
    "sequence": 8,
    "hw_timestamp_ns": 16,
    "sys_timestamp_ns": 24,
    "flags": 32,
    "position_m": 40,
    "orientation_xyzw": 64,
    "dims": 96,
    "number_of_elements": 104,
    "range_start_m": 108,
    "range_step_m": 112,
    "schedule": 116,
    "valid_subcarriers": 120,
    "reserved": 124,
}


def test_cir_header_layout_matches_rust():
    from rascene.cir import CirHeader

    assert ctypes.sizeof(CirHeader) == 128
    assert ctypes.alignment(CirHeader) == 8
    for name, offset in CIR_OFFSETS.items():
        assert getattr(CirHeader, name).offset == offset, name
    assert CirHeader.type_name() == "rascene::CirHeader"


def test_cir_payload_views_as_pairs_by_range_bins():
    from rascene.cir import MAGIC, VERSION, CirHeader, pair_cirs

    header = CirHeader(magic=MAGIC, version=VERSION)
    header.dims[0], header.dims[1] = 256, 3
    payload = np.arange(2 * 256 * 3, dtype=np.float32)
    cirs = pair_cirs(header, payload)
    assert cirs.shape == (256, 3)
    # Pair 5, range bin 2: real part at 2 * (5 * 3 + 2).
    assert cirs[5, 2] == complex(34.0, 35.0)
    with pytest.raises(ValueError):
        pair_cirs(header, payload[:-2])


SCENE_OFFSETS = {
    "magic": 0,
    "sequence": 8,
    "orientation_xyzw": 64,
    "dims": 96,
    "number_of_elements": 108,
    "origin_m": 112,
    "voxel_m": 124,
    "depth_dims": 128,
    "depth_azimuth_deg": 136,
    "depth_elevation_deg": 144,
    "frames": 152,
    "window_frames": 156,
    "fused_slots": 160,
    "occupied_voxels": 164,
    "occupied_db": 168,
    "min_agreement": 172,
    "min_range_m": 176,
    "fusion_us": 180,
    "windows_skipped": 184,
}


def test_the_scene_header_matches_the_rust_layout_and_its_sections_split_the_payload() -> None:
    assert ctypes.sizeof(scene.SceneHeader) == 192 and ctypes.alignment(scene.SceneHeader) == 8
    for name, offset in SCENE_OFFSETS.items():
        assert getattr(scene.SceneHeader, name).offset == offset, name
    assert scene.SceneHeader.type_name() == "rascene::SceneHeader"
    header = scene.SceneHeader(magic=scene.MAGIC, version=scene.VERSION)
    header.dims[:] = [2, 3, 4]
    header.depth_dims[:] = [5, 3]
    header.number_of_elements = 4 * 24 + 15
    values = np.arange(4 * 24 + 15, dtype=np.float32)
    values[24:48] = 0.0
    values[24 + 5] = 1.0
    s = scene.scene(header, values)
    assert s.level_db.shape == (2, 3, 4) and s.level_db[0, 0, 1] == 1.0
    assert s.occupied.sum() == 1 and s.occupied[0, 1, 1]
    assert s.agreeing[0, 0, 0] == 72
    assert s.depth_m.shape == (3, 5) and s.depth_m[0, 0] == 96.0
    with pytest.raises(ValueError, match="scene of"):
        scene.scene(header, values[:-1])
