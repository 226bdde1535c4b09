"""The per-pair channel impulse responses `rascened` publishes on `<prefix>/cir`
when `[outputs.cir] enabled = true` (proto/MESSAGES.md).

The header must stay byte-identical to the `#[repr(C)]` Rust struct
(`proto/src/cir.rs`); the payload is `[f32]` with (re, im) interleaved.
"""

import ctypes
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

MAGIC = 0x52415349  # ASCII "RASI" as a big-endian u32
VERSION = 1
PAIRS = 256
ELEMENTS = 16  # per side: pair p = tx * ELEMENTS + rx


def cir_service_name(prefix: str = "rascene") -> str:
    """Name of the CIR service for `prefix`."""
    return f"{prefix}/cir"


class CirHeader(ctypes.Structure):
    """Header of every CIR sample (128 bytes, alignment 8)."""

    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        ("sequence", ctypes.c_uint64),
        ("hw_timestamp_ns", ctypes.c_uint64),
        ("sys_timestamp_ns", ctypes.c_uint64),
        ("flags", ctypes.c_uint64),
        ("position_m", ctypes.c_double * 3),
        ("orientation_xyzw", ctypes.c_double * 4),
        # [pairs, n_range]; pair p = tx * 16 + rx.
        ("dims", ctypes.c_uint32 * 2),
        # pairs * n_range complex values.
        ("number_of_elements", ctypes.c_uint32),
        ("range_start_m", ctypes.c_float),
        ("range_step_m", ctypes.c_float),
        # 0 one-hot, 1 Hadamard (decoded).
        ("schedule", ctypes.c_uint32),
        ("valid_subcarriers", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; it must equal the Rust `#[type_name(...)]`."""
        return "rascene::CirHeader"


def pair_cirs(header: CirHeader, payload: np.ndarray) -> np.ndarray:
    """The payload (float32, 2 x number_of_elements values) as a complex64 array of shape
    [pairs, n_range], indexed [tx * 16 + rx, range bin]. Copies nothing."""
    if header.magic != MAGIC or header.version != VERSION:
        raise ValueError(f"not a CIR header: magic {header.magic:#x}, version {header.version}")
    pairs, n_range = header.dims[0], header.dims[1]
    values = np.asarray(payload, dtype=np.float32)
    if values.size != 2 * pairs * n_range:
        raise ValueError(f"payload of {values.size} floats; the header says 2 x {pairs} x {n_range}")
    return values.view(np.complex64).reshape(pairs, n_range)


class Cirs(NamedTuple):
    """One frame's channel impulse responses, complex64 of shape (pairs, n_range), indexed
    [tx * 16 + rx, range bin]."""

    header: CirHeader
    data: npt.NDArray[np.complex64]

    # The axes of `data`, in order (the names of `axes()`).
    AXES = ("pair", "range_m")

    def axes(self) -> dict[str, npt.NDArray[np.float64]]:
        """The pair index p = tx * 16 + rx and the range of each bin centre, m."""
        pairs, n_range = self.data.shape
        return {
            "pair": np.arange(pairs, dtype=np.float64),
            "range_m": self.header.range_start_m
            + self.header.range_step_m * np.arange(n_range, dtype=np.float64),
        }

    def by_element(self) -> npt.NDArray[np.complex64]:
        """The same values as (tx, rx, n_range) (a view) for one-hot and Hadamard alike."""
        pairs, n_range = self.data.shape
        return self.data.reshape(ELEMENTS, pairs // ELEMENTS, n_range)


def cirs(header: CirHeader, payload: npt.ArrayLike) -> Cirs:
    """Checked `Cirs` of a header and its float32 payload (see `pair_cirs`)."""
    return Cirs(header, pair_cirs(header, np.asarray(payload)))
