#!/usr/bin/env python3
"""Send a file through the daemon's payload stream and check what the simulated peer received.

Example:
    rascened --sim --peer-output /tmp/peer.records &
    python examples/payload_roundtrip.py video.mp4 --peer-output /tmp/peer.records
    # a daemon of another prefix (rascened --sim --prefix lab):
    python examples/payload_roundtrip.py video.mp4 --prefix lab
"""

import argparse
import sys
import time

from rascene.payload import PayloadSender, default_socket_path, read_peer_records


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("file", help="the file to send")
    parser.add_argument("--prefix", default="rascene", help="the daemon's service prefix (default: rascene)")
    parser.add_argument("--socket", help="ingest socket (default: where rascened --sim of --prefix listens)")
    parser.add_argument("--packet-bytes", type=int, default=8192, help="bytes per packet (<= [payload] max_packet_bytes)")
    parser.add_argument("--peer-output", help="the peer's record file, to check the file arrived intact")
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the peer")
    args = parser.parse_args()

    with open(args.file, "rb") as f:
        data = f.read()
    packets = [data[i : i + args.packet_bytes] for i in range(0, len(data), args.packet_bytes)]
    started = time.monotonic()
    with PayloadSender(args.socket or default_socket_path(args.prefix)) as sender:
        for p in packets:
            sender.send(p)
    print(f"sent {len(data)} bytes in {len(packets)} packets in {time.monotonic() - started:.2f} s")
    if not args.peer_output:
        return 0
    deadline = time.monotonic() + args.timeout
    while True:
        with open(args.peer_output, "rb") as f:
            records = list(read_peer_records(f))
        # A peer file that existed before holds earlier packets: compare the last ones.
        if len(records) >= len(packets):
            received = b"".join(r.payload for r in records[-len(packets) :])
            if received == data:
                rate = len(data) * 8 / (time.monotonic() - started) / 1e6
                print(f"the peer received all {len(data)} bytes intact and in order ({rate:.0f} Mbit/s)")
                return 0
        if time.monotonic() > deadline:
            print(f"the peer has {len(records)} records, not the {len(packets)} sent intact", file=sys.stderr)
            return 1
        time.sleep(0.1)


if __name__ == "__main__":
    sys.exit(main())
