"""The payload helpers, and a live round trip through `rascened --sim` when RASCENED_BIN is set."""

import io
import os
import random
import struct
import subprocess
import time
from pathlib import Path

import pytest

from rascene.payload import PayloadSender, PeerRecord, default_socket_path, read_peer_records


def record(sequence: int, stream_id: int, payload: bytes) -> bytes:
    return struct.pack("<QHI", sequence, stream_id, len(payload)) + payload


def test_peer_records_parse_and_a_partial_last_record_is_left() -> None:
    data = record(0, 1, b"abc") + record(1, 1, b"") + record(2, 7, bytes(range(256)))
    partial = record(3, 1, b"0123456789")[:-4]
    records = list(read_peer_records(io.BytesIO(data + partial)))
    assert records == [PeerRecord(0, 1, b"abc"), PeerRecord(1, 1, b""), PeerRecord(2, 7, bytes(range(256)))]


def test_default_socket_path_follows_the_runtime_directory(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", "/run/user/1234")
    assert default_socket_path() == "/run/user/1234/rascene/payload.sock"
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    monkeypatch.delenv("TMPDIR", raising=False)
    assert default_socket_path() == f"/tmp/rascene-{os.getuid()}/rascene/payload.sock"
    monkeypatch.setenv("TMPDIR", "/var/tmp")
    assert default_socket_path() == f"/var/tmp/rascene-{os.getuid()}/rascene/payload.sock"


def test_a_socket_in_a_directory_anyone_can_write_is_refused(tmp_path: Path) -> None:
    import socket as sockets

    path = tmp_path / "payload.sock"
    server = sockets.socket(sockets.AF_UNIX, sockets.SOCK_STREAM)
    server.bind(str(path))
    server.listen(1)
    PayloadSender(str(path)).close()  # our own, in our own directory
    tmp_path.chmod(0o777)
    with pytest.raises(PermissionError, match="writable by anyone"):
        PayloadSender(str(path))
    server.close()


DAEMON_BIN = os.environ.get("RASCENED_BIN")


@pytest.mark.skipif(not DAEMON_BIN, reason="RASCENED_BIN is not set (path of a built rascened binary)")
def test_two_megabytes_reach_the_simulated_peer_intact(tmp_path: Path, prefix: str) -> None:
    socket_path = tmp_path / "payload.sock"
    config = tmp_path / "rascened.toml"
    config.write_text(f'[payload]\nunix_socket_path = "{socket_path}"\nudp_bind = "127.0.0.1:0"\n')
    peer = tmp_path / "peer.records"
    stderr_path = tmp_path / "rascened.stderr"
    assert DAEMON_BIN is not None
    with open(stderr_path, "wb") as stderr:
        process = subprocess.Popen(
            [DAEMON_BIN, "--sim", "--config", str(config), "--service-prefix", prefix, "--peer-output", str(peer)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=stderr,
        )
    try:
        deadline = time.monotonic() + 60
        while not socket_path.exists():
            assert process.poll() is None, stderr_path.read_text()
            assert time.monotonic() < deadline, "the ingest socket did not appear"
            time.sleep(0.05)
        rng = random.Random(7)
        packets = [rng.randbytes(rng.randint(1, 8192)) for _ in range(256)]
        with PayloadSender(str(socket_path)) as sender:
            for p in packets:
                sender.send(p)
        while True:
            with open(peer, "rb") as f:
                records = list(read_peer_records(f))
            if len(records) >= len(packets):
                break
            assert time.monotonic() < deadline, f"{len(records)} of {len(packets)} at the peer"
            time.sleep(0.05)
        assert [r.sequence for r in records] == list(range(len(packets)))
        assert [r.payload for r in records] == packets
        assert all(r.stream_id == 1 for r in records)
    finally:
        process.terminate()
        process.wait(timeout=30)
    assert process.returncode == 0, stderr_path.read_text()[-4000:]
