"""Rascene datasets: recordings of keyframe windows with the ground truth of each window's
reference keyframe (`proto/RECORDING.md`, "Datasets"), as numpy arrays.

`rascene-dataset build DIR` writes one recording per environment of a collection
(`hwsim dataset --out DIR`); `load(path)` yields its samples, `load_split(DIR, "train")` those
of every environment of a split:

    from rascene import dataset
    for sample in dataset.load_split("collection", "train"):
        x = sample.window.data            # (5, 64, 64, 32) float32: the network's input
        poses = sample.window.relative_matrices   # (5, 4, 4): T_r<-i
        y_depth = sample.truth.depth      # (61, 121) float32, m, NaN: no surface
        y_voxels = sample.truth.occupancy # (64, 64, 32) bool
        lidar = sample.truth.points       # (n, 3) float32, the OS0-128's returns

Everything is in the reference keyframe's sensor frame (x right, y boresight, z up).
"""

import os
import tomllib
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from . import radio_frame, recording, window

MAGIC = 0x52415354  # ASCII "RAST"
VERSION = 1
SCHEMA_NAME = "rascene.GroundTruth"
DATASET_METADATA_NAME = "rascene.dataset"
# GroundTruthHeader.source
SOURCE_SCENE_GEOMETRY = 1
SOURCE_LIDAR = 2


class GroundTruth(NamedTuple):
    """The truth of a keyframe; arrays are read-only views of the message."""

    # The header (`rascene::GroundTruthHeader`) as a structured numpy scalar: fields by name.
    header: np.void
    # (n_elevation, n_azimuth) float32, m; NaN where the ray meets no surface (no return).
    depth: npt.NDArray[np.float32]
    # (n_x, n_y, n_z) bool: the visible surfaces (or the LiDAR's points) voxelised.
    occupancy: npt.NDArray[np.bool_]
    # (n, 3) float32, m: the LiDAR's points inside the depth map's field of view.
    points: npt.NDArray[np.float32]

    @property
    def sequence(self) -> int:
        return int(self.header["sequence"])

    @property
    def source(self) -> int:
        """`SOURCE_SCENE_GEOMETRY` or `SOURCE_LIDAR`: what depth and occupancy come from."""
        return int(self.header["source"])

    def ray_angles_deg(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(azimuth of each column, elevation of each row) of the depth map, deg."""
        na, ne = (int(n) for n in self.header["depth_dims"])
        a0, da = (float(v) for v in self.header["depth_azimuth_deg"])
        e0, de = (float(v) for v in self.header["depth_elevation_deg"])
        return a0 + da * np.arange(na), e0 + de * np.arange(ne)


def ground_truth(message: recording.RecordedMessage) -> GroundTruth:
    """A recorded ground-truth message as arrays; raises `RecordingError` if it is damaged."""
    h = message.header
    where = f"{message.topic}: ground truth of keyframe {int(h['sequence'])}"
    if int(h["magic"]) != MAGIC or int(h["version"]) != VERSION:
        raise recording.RecordingError(f"{where}: magic {int(h['magic']):#x} version {int(h['version'])}")
    nx, ny, nz = (int(n) for n in h["dims"])
    na, ne = (int(n) for n in h["depth_dims"])
    n_points = int(h["points"])
    values = message.payload
    rays, voxels = na * ne, nx * ny * nz
    if values.size != rays + voxels + 3 * n_points:
        raise recording.RecordingError(
            f"{where}: {values.size} values where its header describes "
            f"{rays} rays + {voxels} voxels + 3 x {n_points} points"
        )
    depth = values[:rays].reshape(ne, na)
    occupancy = values[rays : rays + voxels].reshape(nx, ny, nz) == 1.0
    points = values[rays + voxels :].reshape(n_points, 3)
    return GroundTruth(h, depth, occupancy, points)


class Sample(NamedTuple):
    """One window (the network's input) and its reference keyframe's truth (the target)."""

    window: window.Window
    truth: GroundTruth
    # When the window was recorded, CLOCK_REALTIME ns.
    log_time_ns: int


def truth_topics(rec: recording.Recording) -> list[str]:
    """The ground-truth channels of a recording (normally one, `<prefix>/ground_truth`)."""
    return [c.topic for c in rec.channels.values() if c.native and c.schema_name == SCHEMA_NAME]


def load(path: str | os.PathLike[str], *, full_only: bool = True) -> Iterator[Sample]:
    """The samples of a dataset recording, in recorded order: every window with the truth of
    its reference keyframe (`full_only`: only windows of all their keyframes, each a measurement
    with a valid pose, as `rascene-dataset evaluate` takes them)."""
    with recording.open_recording(path) as rec:
        topics = truth_topics(rec)
        if not topics:
            raise recording.RecordingError(
                f"{rec.path}: no ground truth ({SCHEMA_NAME}); write it with rascene-dataset build"
            )
        truths = {}
        for message in rec.messages(topics=topics):
            t = ground_truth(message)
            truths[t.sequence] = t
        for message in rec.messages(kinds=[recording.Kind.WINDOW]):
            w = recording.decode(message)
            assert isinstance(w, window.Window)
            h = w.header
            if full_only and not _full(h):
                continue
            truth = truths.get(int(h.sequence))
            if truth is None:
                continue
            yield Sample(w, truth, message.log_time_ns)


def _full(h: window.WindowHeader) -> bool:
    if h.frames < h.capacity:
        return False
    slots = h.used_slots()
    if any(s.flags & radio_frame.NOT_A_MEASUREMENT for s in slots):
        return False
    return all(s.relative_valid == 1 for s in slots[:-1])


def split(directory: str | os.PathLike[str]) -> dict[str, list[str]]:
    """A collection's `split.toml`: {"train": [...], "test": [...]} environment names (and its
    "seed")."""
    with open(os.path.join(directory, "split.toml"), "rb") as f:
        return tomllib.load(f)


def load_split(
    directory: str | os.PathLike[str], which: str = "train", *, full_only: bool = True
) -> Iterator[Sample]:
    """The samples of every environment of split `which` ("train" or "test") of a collection
    recorded by `rascene-dataset build`, environment by environment."""
    names = split(directory).get(which)
    if names is None:
        raise ValueError(f"split {which!r}: accepted train, test")
    for name in sorted(names):
        path = os.path.join(directory, f"{name}.mcap")
        if not os.path.exists(path):
            raise recording.RecordingError(f"{path} is not recorded (rascene-dataset build {directory})")
        yield from load(path, full_only=full_only)
