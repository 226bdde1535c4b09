"""The per-pair channel impulse responses `rascened` publishes on `<prefix>/cir`
when `[outputs.cir] enabled = true` (proto/MESSAGES.md).

The header must stay byte-identical to the `#[repr(C)]` Rust struct
(`proto/src/cir.rs`); the payload is `[f32]` with (re, im) interleaved.
"""

import ctypes

import numpy as np

MAGIC = 0x52415349  # ASCII "RASI" as a big-endian u32
VERSION = 1
PAIRS = 256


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
