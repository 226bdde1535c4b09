#!/usr/bin/env python3
"""What crosses the Zenoh tunnel: run `measure.py record` on both sides of it (the device's
iceoryx2 domain and the consumer's) at once, then `measure.py compare DEVICE CONSUMER`.

`record` subscribes to a daemon's outputs (radio frames, voxel grids, points, keyframe windows,
status) through the `rascene` package, exactly as any consumer does, and writes one JSON line per
sample: service, sequence, the frame's stamp (sys_timestamp_ns), when it was received
(CLOCK_REALTIME, ns), its size and the SHA-256 of its header and payload bytes.

`compare` matches the two sides by (service, sequence) and prints per service: samples on each
side, how many of the common ones are byte-identical, the sequence gaps on the consumer's side
(between its first and last sample, and against the device's samples of that span), the added
latency (consumer receipt minus device receipt, p50 and p99) and the consumer's throughput.
Both sides must run on one host (one clock), as in deploy/zenoh/two-hosts.sh.
"""

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

SERVICES = ("radio_frame", "voxel_grid", "points", "window", "status")
POLL_S = 0.001


def subscribers(prefix: str) -> dict:
    from rascene import (
        PointsSubscriber,
        RadioFrameSubscriber,
        ServiceUnavailableError,
        VoxelGridSubscriber,
        WindowSubscriber,
    )
    from rascene.status import StatusSubscriber

    makers = {
        "radio_frame": lambda: RadioFrameSubscriber(prefix),
        "voxel_grid": lambda: VoxelGridSubscriber(prefix),
        "points": lambda: PointsSubscriber(prefix),
        "window": lambda: WindowSubscriber(prefix),
        "status": lambda: StatusSubscriber(prefix),
    }
    opened = {}
    for name, make in makers.items():
        try:
            opened[name] = make()
        except ServiceUnavailableError:
            pass
    return opened


def sample_bytes(name: str, sample) -> bytes:
    if name == "status":
        return bytes(sample)
    # (header, payload array, ...): the bytes as published, header then payload.
    header, payload, *_ = sample
    return bytes(header) + np.ascontiguousarray(payload).tobytes()


def sequence_and_stamp(name: str, sample) -> tuple[int, int]:
    # The Python headers name the stamp's fields flat, as the status does.
    header = sample if name == "status" else sample[0]
    return header.sequence, header.sys_timestamp_ns


def kind_of(sample) -> str:
    from rascene import Points, RadioFrame, VoxelGrid, Window

    kinds = {RadioFrame: "radio_frame", VoxelGrid: "voxel_grid", Points: "points", Window: "window"}
    return kinds.get(type(sample), "status")


def record_zenoh(endpoint: str, seconds: float, out: Path) -> None:
    """As `record`, from the tunnel's zenoh data with `rascene.tunnel` (no iceoryx2)."""
    from rascene.tunnel import TunnelSubscriber

    deadline = time.monotonic() + seconds
    with TunnelSubscriber(endpoint) as tunnel, open(out, "w") as lines:
        while time.monotonic() < deadline:
            sample = tunnel.try_receive()
            if sample is None:
                time.sleep(POLL_S)
                continue
            write(lines, kind_of(sample), sample, time.time_ns())


def write(lines, name: str, sample, received_ns: int) -> None:
    data = sample_bytes(name, sample)
    sequence, stamp = sequence_and_stamp(name, sample)
    lines.write(json.dumps({
        "service": name, "sequence": sequence, "stamp_ns": stamp, "received_ns": received_ns,
        "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(),
    }) + "\n")  # fmt: skip


def record(prefix: str, seconds: float, out: Path) -> None:
    deadline = time.monotonic() + seconds
    opened: dict = {}
    last_status_sequence = None
    with open(out, "w") as lines:
        while time.monotonic() < deadline:
            if len(opened) < len(SERVICES):
                opened.update({k: v for k, v in subscribers(prefix).items() if k not in opened})
            received = False
            for name, subscriber in opened.items():
                while True:
                    if name == "status":
                        sample = subscriber.try_latest()
                        if sample is None or sample.sequence == last_status_sequence:
                            break
                        last_status_sequence = sample.sequence
                    else:
                        sample = subscriber.try_receive()
                        if sample is None:
                            break
                    write(lines, name, sample, time.time_ns())
                    received = True
                    if name == "status":
                        break
            if not received:
                time.sleep(POLL_S)


FORGED_SEQUENCE = 10**12


def forged_frame(i: int) -> bytes:
    import ctypes

    from rascene.radio_frame import MAGIC, VERSION, RadioFrameHeader

    header = RadioFrameHeader(magic=MAGIC, version=VERSION)
    header.sequence = FORGED_SEQUENCE + i
    header.sys_timestamp_ns = time.time_ns()
    header.dims[:] = (1, 1, 1)
    header.number_of_elements = 1
    return bytes(header) + bytes(ctypes.c_float(1.0))


def forge_zenoh(endpoint: str, count: int) -> None:
    """Puts `count` radio frames of this side's own on the key the device's radio frames come
    on, from a plain zenoh session: what a hostile peer of the tunnel would try."""
    import json as json_

    import zenoh
    from rascene.radio_frame import MAGIC
    from rascene.tunnel import CHANNEL_KEYS

    config = zenoh.Config.from_json5(json_.dumps({
        "mode": "client", "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }))  # fmt: skip
    with zenoh.open(config) as session:
        subscriber = session.declare_subscriber(CHANNEL_KEYS)
        deadline = time.monotonic() + 10
        key = None
        while key is None and time.monotonic() < deadline:
            sample = subscriber.try_recv()
            if sample is None:
                time.sleep(0.01)
            elif int.from_bytes(sample.payload.to_bytes()[:4], "little") == MAGIC:
                key = str(sample.key_expr)
        if key is None:
            raise SystemExit("no radio frame came through the tunnel: no key to forge on")
        for i in range(count):
            session.put(key, forged_frame(i))
            time.sleep(0.05)


def forge(prefix: str, count: int) -> None:
    """Publishes `count` radio frames of this side's own on `<prefix>/radio_frame` (sequence
    from FORGED_SEQUENCE): what a hostile consumer would try, to see whether the device's
    consumers receive them."""
    import ctypes

    import iceoryx2 as iox2
    from rascene.radio_frame import RadioFrameHeader
    from rascene.subscriber import RadioFramePayload

    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    name = iox2.ServiceName.new(f"{prefix}/radio_frame")
    service = node.service_builder(name).publish_subscribe(RadioFramePayload)
    service = service.user_header(RadioFrameHeader).open()
    publisher = service.publisher_builder().initial_max_slice_len(1).create()
    for i in range(count):
        data = forged_frame(i)
        sample = publisher.loan_slice_uninit(1)
        header_size = len(data) - 4
        ctypes.memmove(sample.user_header_ptr, data[:header_size], header_size)
        ctypes.memmove(sample.payload_ptr, data[header_size:], 4)
        sample.assume_init().send()
        time.sleep(0.05)
    publisher.delete()


def forged(path: Path) -> int:
    """Samples of `path` (a `record` output) that `forge` made."""
    return sum(s >= FORGED_SEQUENCE for s in load(path).get("radio_frame", {}))


def load(path: Path) -> dict[str, dict[int, dict]]:
    by_service: dict[str, dict[int, dict]] = {}
    for line in path.read_text().splitlines():
        sample = json.loads(line)
        by_service.setdefault(sample["service"], {})[sample["sequence"]] = sample
    return by_service


def compare(device_path: Path, consumer_path: Path) -> int:
    device, consumer = load(device_path), load(consumer_path)
    print(f"{'service':<12} {'device':>7} {'consumer':>8} {'identical':>9} {'differ':>6} "
          f"{'gaps':>5} {'p50 ms':>7} {'p99 ms':>7} {'MB/s':>6}")  # fmt: skip
    differing = 0
    for name in SERVICES:
        here, there = device.get(name, {}), consumer.get(name, {})
        common = sorted(set(here) & set(there))
        identical = sum(here[s]["sha256"] == there[s]["sha256"] for s in common)
        differing += len(common) - identical
        gaps = 0
        if there:
            first, last = min(there), max(there)
            # Sequences the device received in the consumer's span that never arrived there.
            gaps = sum(1 for s in here if first <= s <= last and s not in there)
        added = np.array([there[s]["received_ns"] - here[s]["received_ns"] for s in common]) / 1e6
        p50, p99 = np.percentile(added, [50, 99]) if len(added) else (np.nan, np.nan)
        seconds = 0.0
        if len(there) > 1:
            times = [v["received_ns"] for v in there.values()]
            seconds = (max(times) - min(times)) / 1e9
        rate = sum(v["bytes"] for v in there.values()) / seconds / 1e6 if seconds else 0.0
        print(f"{name:<12} {len(here):>7} {len(there):>8} {identical:>9} "
              f"{len(common) - identical:>6} {gaps:>5} {p50:>7.1f} {p99:>7.1f} {rate:>6.1f}")  # fmt: skip
    return 1 if differing else 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    rec = commands.add_parser("record", help="receive for a while, one JSON line per sample")
    rec.add_argument("--prefix", default="rascene")
    rec.add_argument("--seconds", type=float, default=20.0)
    rec.add_argument("--out", type=Path, required=True)
    rec.add_argument("--zenoh", metavar="ENDPOINT", help="from the tunnel's zenoh data instead")
    cmp = commands.add_parser("compare", help="the two sides of the tunnel, per service")
    cmp.add_argument("device", type=Path)
    cmp.add_argument("consumer", type=Path)
    fake = commands.add_parser("forge", help="publish radio frames of this side's own")
    fake.add_argument("--prefix", default="rascene")
    fake.add_argument("--count", type=int, default=20)
    fake.add_argument("--zenoh", metavar="ENDPOINT", help="put on the tunnel's key instead")
    count = commands.add_parser("forged", help="how many forged frames a record holds")
    count.add_argument("record", type=Path)
    args = parser.parse_args()
    if args.command == "record":
        if args.zenoh:
            record_zenoh(args.zenoh, args.seconds, args.out)
        else:
            record(args.prefix, args.seconds, args.out)
        return 0
    if args.command == "forge":
        if args.zenoh:
            forge_zenoh(args.zenoh, args.count)
        else:
            forge(args.prefix, args.count)
        return 0
    if args.command == "forged":
        print(forged(args.record))
        return 0
    return compare(args.device, args.consumer)


if __name__ == "__main__":
    sys.exit(main())
