"""Python access to what the Rascene sensing daemon `rascened` publishes (radio frames, voxel
grids, points, CIRs, windows, scenes, status: `rascene.subscriber`), and to its recordings
(`rascene.recording`).

Importing the package sets iceoryx2's log level to errors only, unless `IOX2_LOG_LEVEL` says
otherwise: its warnings (such as "No config file was loaded") are not the user's business.
"""

import iceoryx2 as _iox2

from . import cir, points, pose, recording, scene, status, voxel_grid, window

__version__ = "0.1.0"

_iox2.set_log_level_from_env_or(_iox2.LogLevel.Error)

from .radio_frame import (
    ADC_CLIPPED,
    CALIBRATED,
    CLOCK_UNSETTLED,
    CLOCK_UNSYNCHRONISED,
    INCOMPLETE,
    NOT_A_MEASUREMENT,
    PAYLOAD,
    RF_OFF,
    MAGIC,
    POSE_VALID,
    SIMULATED,
    VERSION,
    Cell,
    FrameFlags,
    RadioFrame,
    RadioFrameError,
    RadioFrameHeader,
    azimuth_axis_deg,
    elevation_axis_deg,
    format_flags,
    range_axis_m,
    strongest_cell,
    validate_header,
)
from .recording import (
    RecordedMessage,
    Recording,
    RecordingError,
    open_recording,
    radio_frame_cells,
)
from .status import DaemonStatus, StatusSubscriber
from .cir import Cirs
from .points import Points
from .subscriber import (
    DEFAULT_PREFIX,
    CirSubscriber,
    PointsSubscriber,
    RadioFramePayload,
    RadioFrameSubscriber,
    SceneSubscriber,
    ServiceUnavailableError,
    Subscriber,
    VoxelGridSubscriber,
    WindowSubscriber,
    radio_frame_service_name,
)
from .scene import Scene
from .voxel_grid import VoxelGrid
from .window import Window

__all__ = [
    "__version__",
    "cir",
    "points",
    "pose",
    "recording",
    "scene",
    "status",
    "voxel_grid",
    "window",
    "ADC_CLIPPED",
    "CALIBRATED",
    "CLOCK_UNSETTLED",
    "CLOCK_UNSYNCHRONISED",
    "DEFAULT_PREFIX",
    "INCOMPLETE",
    "NOT_A_MEASUREMENT",
    "PAYLOAD",
    "RF_OFF",
    "MAGIC",
    "POSE_VALID",
    "SIMULATED",
    "VERSION",
    "Cell",
    "CirSubscriber",
    "Cirs",
    "DaemonStatus",
    "FrameFlags",
    "Points",
    "PointsSubscriber",
    "RadioFrame",
    "RadioFrameError",
    "RadioFrameHeader",
    "RadioFramePayload",
    "RadioFrameSubscriber",
    "RecordedMessage",
    "Recording",
    "RecordingError",
    "Scene",
    "SceneSubscriber",
    "ServiceUnavailableError",
    "StatusSubscriber",
    "Subscriber",
    "VoxelGrid",
    "VoxelGridSubscriber",
    "Window",
    "WindowSubscriber",
    "azimuth_axis_deg",
    "elevation_axis_deg",
    "format_flags",
    "open_recording",
    "radio_frame_cells",
    "radio_frame_service_name",
    "range_axis_m",
    "strongest_cell",
    "validate_header",
]
