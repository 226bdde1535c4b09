"""The dataset loader against a collection built by the real tools: `hwsim dataset`, then
`rascene-dataset build` (the daemon on its simulated board, in that process).

Runs only when RASCENED_BIN names the daemon binary (hwsim and rascene-dataset beside it).
"""

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rascene import dataset

DAEMON_BIN = os.environ.get("RASCENED_BIN")
pytestmark = pytest.mark.skipif(
    not DAEMON_BIN, reason="RASCENED_BIN is not set (path of a built rascened binary)"
)


@pytest.fixture(scope="module")
def collection(tmp_path_factory: pytest.TempPathFactory) -> Path:
    assert DAEMON_BIN
    bin_dir = Path(DAEMON_BIN).parent
    out = tmp_path_factory.mktemp("collection")
    subprocess.run(
        [bin_dir / "hwsim", "dataset", "--out", out, "--environments", "2",
         "--test-environments", "1", "--duration-s", "10"],
        check=True, timeout=60,
    )
    test = dataset.split(out)["test"]
    subprocess.run(
        [bin_dir / "rascene-dataset", "build", out, "--only", ",".join(test)],
        check=True, timeout=600,
    )
    return out


def test_a_built_environment_loads_as_windows_with_their_truth(collection: Path) -> None:
    names = dataset.split(collection)
    assert len(names["train"]) == 1 and len(names["test"]) == 1
    samples = list(dataset.load_split(collection, "test"))
    # Keyframes at 0, 2, ... 10 s: the windows of five from 8 s on.
    assert 2 <= len(samples) <= 3
    for s in samples:
        w, t = s.window, s.truth
        h = w.header
        assert w.data.shape == (5, 64, 64, 32) and w.data.dtype == np.float32
        assert w.relative_matrices.shape == (5, 4, 4)
        assert h.frames == h.capacity == 5
        # The truth is the reference keyframe's, with the simulator's (true) pose.
        assert t.sequence == h.sequence
        assert int(t.header["hw_timestamp_ns"]) == h.hw_timestamp_ns
        assert np.allclose(np.asarray(t.header["position_m"]), list(h.position_m), atol=1e-6)
        assert t.source == dataset.SOURCE_SCENE_GEOMETRY
        assert t.depth.shape == (61, 121) and t.occupancy.shape == (64, 64, 32)
        # A closed room: every ray meets a surface within its extent (at most 8 x 10 x 3.2 m).
        assert int(t.header["depth_valid"]) == np.isfinite(t.depth).sum() > 0.9 * t.depth.size
        assert np.nanmax(t.depth) < 13.5 and np.nanmin(t.depth) > 0.3
        assert t.occupancy.sum() == int(t.header["occupied_voxels"]) > 500
        # The LiDAR's points lie in the field of view, at the depth map's ranges or beyond
        # (what the ray grid's cell sees first may be nearer than a point between its rays).
        assert t.points.shape[1] == 3 and len(t.points) > 5000
        azimuth, elevation = t.ray_angles_deg()
        assert (azimuth[0], azimuth[-1], elevation[0], elevation[-1]) == (-60, 60, -30, 30)
        ranges = np.linalg.norm(t.points, axis=1)
        az = np.degrees(np.arctan2(t.points[:, 0], t.points[:, 1]))
        el = np.degrees(np.arcsin(t.points[:, 2] / ranges))
        assert np.all(np.abs(az) <= 60.5) and np.all(np.abs(el) <= 30.5)
        column = np.clip(np.rint(az + 60).astype(int), 0, 120)
        row = np.clip(np.rint(el + 30).astype(int), 0, 60)
        along = t.depth[row, column]
        seen = np.isfinite(along)
        assert np.median(np.abs(ranges[seen] - along[seen])) < 0.1


def test_an_environment_not_recorded_yet_is_refused_naming_the_tool(collection: Path) -> None:
    from rascene import recording

    # Only the test environment was built.
    with pytest.raises(recording.RecordingError, match="is not recorded .rascene-dataset build"):
        list(dataset.load_split(collection, "train"))
    with pytest.raises(ValueError, match="accepted train, test"):
        list(dataset.load_split(collection, "validation"))
