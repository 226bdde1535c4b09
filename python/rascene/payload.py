"""The daemon's payload ingest (Unix stream socket) and the simulated peer's record file.

Wire protocol (daemon/src/payload/mod.rs): each packet is a u32 little-endian length then the
payload, 1 to `[payload] max_packet_bytes` bytes. The daemon replies only to refuse a packet:
u32 LE length M, u8 code, u64 LE frame index, M - 9 bytes of UTF-8 reason.

Peer records (`rascened --sim --peer-output FILE`): u64 LE sequence, u16 LE stream id,
u32 LE payload length, payload; in sequence order.
"""

from __future__ import annotations

import os
import socket
import struct
from dataclasses import dataclass
from typing import BinaryIO, Iterator, Optional

_RECORD_HEADER = struct.Struct("<QHI")


def default_socket_path(prefix: str = "rascene") -> str:
    """Where `rascened --sim --service-prefix PREFIX` listens by default:
    $XDG_RUNTIME_DIR/PREFIX/payload.sock, else $TMPDIR (or /tmp)/rascene-<uid>/PREFIX/payload.sock."""
    runtime = os.environ.get("XDG_RUNTIME_DIR") or os.path.join(
        os.environ.get("TMPDIR") or "/tmp", f"rascene-{os.getuid()}"
    )
    return os.path.join(runtime, prefix, "payload.sock")


def check_server(sock: socket.socket, path: str) -> None:
    """Refuses a server another user may have put in the daemon's place, as `rascene` does: it
    must run as root or as the owner of the socket's directory, which nobody else may write."""
    creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    _, server_uid, _ = struct.unpack("3i", creds)
    directory = os.path.dirname(os.path.abspath(path))
    st = os.stat(directory)
    if server_uid not in (0, st.st_uid):
        raise PermissionError(
            f"{path}: the server runs as uid {server_uid}, but {directory} belongs to uid {st.st_uid}: "
            "not the daemon's socket, refusing to send to it"
        )
    if st.st_mode & 0o002 and not st.st_mode & 0o1000:
        raise PermissionError(f"{path}: {directory} is writable by anyone, refusing to send to it")


class PayloadSender:
    """A connection to the ingest socket; `send` blocks while the radio cannot keep up."""

    def __init__(self, path: Optional[str] = None) -> None:
        self.path = path or default_socket_path()
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._socket.connect(self.path)
        try:
            check_server(self._socket, self.path)
        except PermissionError:
            self._socket.close()
            raise

    def send(self, packet: bytes) -> None:
        if not packet:
            raise ValueError("a packet has 1 or more bytes")
        self._socket.sendall(struct.pack("<I", len(packet)) + packet)

    def close(self) -> None:
        self._socket.close()

    def __enter__(self) -> "PayloadSender":
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


@dataclass(frozen=True)
class PeerRecord:
    sequence: int
    stream_id: int
    payload: bytes


def read_peer_records(stream: BinaryIO) -> Iterator[PeerRecord]:
    """The complete records of a peer output file (a partial last record is left unread)."""
    while True:
        header = stream.read(_RECORD_HEADER.size)
        if len(header) < _RECORD_HEADER.size:
            return
        sequence, stream_id, length = _RECORD_HEADER.unpack(header)
        payload = stream.read(length)
        if len(payload) < length:
            return
        yield PeerRecord(sequence, stream_id, payload)
