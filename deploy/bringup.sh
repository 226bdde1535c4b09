#!/bin/sh
# Bench bring-up of a Rascene board, in order; stops at the first step that fails.
#
#   deploy/bringup.sh [rascened options]      e.g. --config /etc/rascene/rascened.toml
#
# 1. board: bitstream and register-map version, Sivers chip id and temperature, board clock,
#    beam tables written and read back, every Tx/Rx pair's leakage path over the noise.
# 2. calibration (only with REFLECTOR="x,y,z", a corner reflector's apex in m, sensor frame):
#    background with nothing in front of the array, then the reflector; writes CALIBRATION.
# 3. soak: the daemon for SOAK_SECONDS (default 60): frame rate, drops, faults, RF, latency.
#
# Environment: RASCENED (default rascened), SOAK_SECONDS, REFLECTOR, CALIBRATION (default
# ./rascene-calibration.bin). Runs against `hwsim serve` too (its DIR/rascened.toml as --config).
set -eu
RASCENED=${RASCENED:-rascened}
SOAK_SECONDS=${SOAK_SECONDS:-60}
CALIBRATION=${CALIBRATION:-./rascene-calibration.bin}

echo "== 1. board"
"$RASCENED" "$@" bringup board
if [ -n "${REFLECTOR:-}" ]; then
    echo "== 2. calibration: clear the field of view, then press Enter"
    read -r _
    "$RASCENED" "$@" calibrate background --output "$CALIBRATION"
    echo "== 2. calibration: place the corner reflector at $REFLECTOR (m), then press Enter"
    read -r _
    "$RASCENED" "$@" calibrate reflector --position "$REFLECTOR" --background "$CALIBRATION" --output "$CALIBRATION"
    echo "calibration written to $CALIBRATION: set [sensing] calibration_file to it"
else
    echo "== 2. calibration skipped (set REFLECTOR=x,y,z to run it)"
fi
echo "== 3. soak, $SOAK_SECONDS s"
"$RASCENED" "$@" bringup soak --seconds "$SOAK_SECONDS"
echo "bring-up: PASS"
