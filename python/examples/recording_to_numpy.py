#!/usr/bin/env python3
"""Turn a rascene recording into numpy arrays: radio frames, their timestamps and poses.

A starting point for offline work on `rascene record` files (MCAP): it prints what the
recording holds, the strongest cell of each radio frame beyond the near range, and with
--output saves the frames as one .npz (cubes `(frames, n_range, n_el, n_az)`, sequences,
timestamps, poses, the axes).

Example:
    rascened --sim &
    rascene record -o run.mcap --frames 50
    python examples/recording_to_numpy.py run.mcap --output run.npz
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from rascene import (
    azimuth_axis_deg,
    elevation_axis_deg,
    format_flags,
    open_recording,
    range_axis_m,
    strongest_cell,
)
from rascene.recording import RecordingError, radio_frame


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path, help="an MCAP file written by rascene record")
    parser.add_argument("--output", type=Path, help="save the radio frames to this .npz")
    parser.add_argument(
        "--min-range-m",
        type=float,
        default=1.0,
        help="ignore cells nearer than this (the Tx->Rx leakage; default %(default)s m)",
    )
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        with open_recording(args.recording) as recording:
            print(f"{args.recording}: {recording.metadata}")
            for topic in recording.topics():
                print(f"  {topic}: {recording.channels[topic].message_count} messages")
            cubes, sequences, times_ns, positions, orientations = [], [], [], [], []
            header = None
            for message in recording.messages(kinds=["radio_frame"]):
                header, cube = radio_frame(message)
                cell = strongest_cell(header, cube, min_range_m=args.min_range_m)
                print(
                    f"frame {header.sequence}: strongest {cell.value:.1f} at {cell.range_m:.2f} m, "
                    f"azimuth {cell.azimuth_deg:+.1f} deg, elevation {cell.elevation_deg:+.1f} deg "
                    f"({format_flags(header.flags)})"
                )
                cubes.append(cube)
                sequences.append(header.sequence)
                times_ns.append(header.sys_timestamp_ns)
                positions.append(list(header.position_m))
                orientations.append(list(header.orientation_xyzw))
    except (OSError, RecordingError, ImportError) as error:
        print(f"{args.recording}: {error}", file=sys.stderr)
        return 1
    if header is None:
        print(f"{args.recording}: no radio frames", file=sys.stderr)
        return 1
    if args.output is not None:
        np.savez(
            args.output,
            frames=np.stack(cubes),
            sequence=np.array(sequences, dtype=np.uint64),
            sys_timestamp_ns=np.array(times_ns, dtype=np.uint64),
            position_m=np.array(positions),
            orientation_xyzw=np.array(orientations),
            range_m=range_axis_m(header),
            elevation_deg=elevation_axis_deg(header),
            azimuth_deg=azimuth_axis_deg(header),
        )
        print(f"{args.output}: {len(cubes)} frames of {cubes[0].shape} (range, elevation, azimuth)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
