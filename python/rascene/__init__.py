"""Python access to the radio frames of the Rascene sensing daemon `rascened`."""

from . import pose, window

from .radio_frame import (
    ADC_CLIPPED,
    CALIBRATED,
    INCOMPLETE,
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
from .subscriber import (
    DEFAULT_PREFIX,
    RadioFramePayload,
    RadioFrameSubscriber,
    ServiceUnavailableError,
    radio_frame_service_name,
)

__all__ = [
    "pose",
    "window",
    "ADC_CLIPPED",
    "CALIBRATED",
    "DEFAULT_PREFIX",
    "INCOMPLETE",
    "MAGIC",
    "POSE_VALID",
    "SIMULATED",
    "VERSION",
    "Cell",
    "FrameFlags",
    "RadioFrame",
    "RadioFrameError",
    "RadioFrameHeader",
    "RadioFramePayload",
    "RadioFrameSubscriber",
    "ServiceUnavailableError",
    "azimuth_axis_deg",
    "elevation_axis_deg",
    "format_flags",
    "radio_frame_service_name",
    "range_axis_m",
    "strongest_cell",
    "validate_header",
]
