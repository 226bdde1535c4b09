#!/usr/bin/env bash
# The Zenoh tunnel between two hosts, on one machine: a "device" and a "consumer" network
# namespace made here, joined only by a veth pair with addresses given here (nothing reaches
# any other host), each with an iceoryx2 domain of its own (root path and prefix). The device
# runs `rascened --sim` and the tunnel with deploy/zenoh/device.json5, the consumer the tunnel
# with deploy/zenoh/workstation.json5 (their endpoints set to the veth's addresses), both with
# the allow-list of deploy/zenoh/rascene-zenoh-tunnel.service. measure.py records what each side
# receives; each phase prints the comparison (README "Consume on another host" has the figures).
#
# Phases: the link at 1 Gbit/s; at 100 Mbit/s (less than the radio frames need); the link down
# for 5 s and up again; a consumer publishing radio frames of its own towards the device, with
# the device's access rule and (to show what it stops) without it.
#
# Needs root (ip netns, tc), the tunnel (TUNNEL, default iox2-link-tunnel-zenoh on PATH:
# `cargo install --locked iceoryx2-integrations-zenoh-link-tunnel-cli@0.10.0`), the release
# binaries (RASCENE_BIN_DIR, default target/release) and the Python of ./test.sh (.venv).
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/../.." && pwd)
bin=${RASCENE_BIN_DIR:-$repo/target/release}
tunnel=${TUNNEL:-iox2-link-tunnel-zenoh}
python=${PYTHON:-$repo/.venv/bin/python}
phase_s=${PHASE_SECONDS:-20}
command -v "$tunnel" >/dev/null || { echo "two-hosts: no tunnel binary '$tunnel' (TUNNEL=...)" >&2; exit 2; }
[ "$(id -u)" -eq 0 ] || { echo "two-hosts: needs root (ip netns, tc)" >&2; exit 2; }

id=$$
prefix=twohosts$id
device_ns=rz-device-$id
consumer_ns=rz-consumer-$id
device_if=rzd$id
consumer_if=rzc$id
device_ip=10.231.$((id % 250)).1
consumer_ip=10.231.$((id % 250)).2
work=$(mktemp -d /tmp/rascene-two-hosts.XXXXXX)
pids=()

cleanup() {
    # Every process in the namespaces (a background function's $! is its subshell, not them).
    for signal in TERM KILL; do
        for ns in "$device_ns" "$consumer_ns"; do
            for pid in $(ip netns pids "$ns" 2>/dev/null); do kill -s "$signal" "$pid" 2>/dev/null || true; done
        done
        [ "$signal" = TERM ] && sleep 2
    done
    for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
    wait 2>/dev/null || true
    ip netns del "$device_ns" 2>/dev/null || true
    ip netns del "$consumer_ns" 2>/dev/null || true
    rm -rf "$work/device/root" "$work/consumer/root"
    echo "two-hosts: logs and records in $work"
}
trap cleanup EXIT

ip netns add "$device_ns"
ip netns add "$consumer_ns"
ip link add "$device_if" type veth peer name "$consumer_if"
ip link set "$device_if" netns "$device_ns"
ip link set "$consumer_if" netns "$consumer_ns"
ip -n "$device_ns" addr add "$device_ip/24" dev "$device_if"
ip -n "$consumer_ns" addr add "$consumer_ip/24" dev "$consumer_if"
for ns in "$device_ns" "$consumer_ns"; do ip -n "$ns" link set lo up; done
ip -n "$device_ns" link set "$device_if" up
ip -n "$consumer_ns" link set "$consumer_if" up

# Each side's iceoryx2 domain: config/iceoryx2.toml in its working directory.
for side in device consumer; do
    mkdir -p "$work/$side/config" "$work/$side/root"
    chmod 0750 "$work/$side/root"
    printf '[global]\nroot-path = "%s/"\nprefix = "rz%s_"\n' "$work/$side/root" "${side:0:1}$id" \
        >"$work/$side/config/iceoryx2.toml"
done
endpoint="tcp/192.0.2.10:7447"
sed "s|$endpoint|tcp/$device_ip:7447|" "$here/device.json5" >"$work/device/zenoh.json5"
sed "s|$endpoint|tcp/$device_ip:7447|" "$here/workstation.json5" >"$work/consumer/zenoh.json5"
# The device's configuration without its access rule, for the last phase.
"$python" - "$work/device/zenoh.json5" "$work/device/zenoh-open.json5" <<'EOF'
import re, sys
text = open(sys.argv[1]).read()
open(sys.argv[2], "w").write(re.sub(r"enabled: true,\n    default_permission", "enabled: false,\n    default_permission", text))
EOF

# The unit's allow-list, for this prefix.
allow=()
for service in $(grep -o -- '-a rascene/[a-z_]*' "$here/rascene-zenoh-tunnel.service" | cut -d/ -f2); do
    allow+=(-a "$prefix/$service")
done
[ ${#allow[@]} -gt 0 ] || { echo "two-hosts: no allow-list in the unit" >&2; exit 1; }

in_side() { # SIDE COMMAND...: in its namespace and domain
    local side=$1; shift
    local ns=$device_ns; [ "$side" = consumer ] && ns=$consumer_ns
    (cd "$work/$side" && exec ip netns exec "$ns" "$@")
}

in_side device "$bin/rascened" --sim --service-prefix "$prefix" >"$work/device/rascened.log" 2>&1 &
pids+=($!)
sleep 3
start_device_tunnel() { # CONFIG
    in_side device "$tunnel" -z "$1" "${allow[@]}" --reactive --listener "$prefix/radio_frame" --poll 20 \
        >>"$work/device/tunnel.log" 2>&1 &
    device_tunnel=$!
    pids+=($device_tunnel)
}
start_device_tunnel "$work/device/zenoh.json5"
in_side consumer "$tunnel" -z "$work/consumer/zenoh.json5" "${allow[@]}" --reactive --poll 20 \
    >"$work/consumer/tunnel.log" 2>&1 &
pids+=($!)
sleep 5

measure() { # NAME [ACTION]: both sides record for phase_s while ACTION runs, then compare
    local name=$1 action=${2:-}
    echo "== $name"
    PYTHONPATH="$repo/python" in_side device "$python" "$here/measure.py" record --prefix "$prefix" \
        --seconds "$phase_s" --out "$work/$name.device.jsonl" &
    local a=$!
    PYTHONPATH="$repo/python" in_side consumer "$python" "$here/measure.py" record --prefix "$prefix" \
        --seconds "$phase_s" --out "$work/$name.consumer.jsonl" &
    local b=$!
    [ -n "$action" ] && eval "$action"
    wait "$a" "$b"
    PYTHONPATH="$repo/python" "$python" "$here/measure.py" compare "$work/$name.device.jsonl" \
        "$work/$name.consumer.jsonl" || echo "   (samples differ)"
}

shape() { # RATE: the device's egress towards the consumer
    ip netns exec "$device_ns" tc qdisc replace dev "$device_if" root tbf rate "$1" burst 1mb latency 100ms
}

shape 1gbit
measure link-1gbit
shape 100mbit
measure link-100mbit
shape 1gbit
sleep 3
measure link-down-5s "(sleep 5; ip -n $consumer_ns link set $consumer_if down; sleep 5; ip -n $consumer_ns link set $consumer_if up) &"

measure_zenoh() { # NAME: the consumer's side read with rascene.tunnel (eclipse-zenoh only)
    local name=$1
    echo "== $name"
    PYTHONPATH="$repo/python" in_side device "$python" "$here/measure.py" record --prefix "$prefix" \
        --seconds "$phase_s" --out "$work/$name.device.jsonl" &
    local a=$!
    PYTHONPATH="$repo/python" in_side consumer "$python" "$here/measure.py" record \
        --zenoh "tcp/$device_ip:7447" --seconds "$phase_s" --out "$work/$name.consumer.jsonl"
    wait "$a"
    PYTHONPATH="$repo/python" "$python" "$here/measure.py" compare "$work/$name.device.jsonl" \
        "$work/$name.consumer.jsonl" || echo "   (samples differ)"
}
measure_zenoh zenoh-only-consumer

forge() { # NAME HOW...: the device records while the consumer side forges radio frames HOW
    local name=$1; shift
    PYTHONPATH="$repo/python" in_side device "$python" "$here/measure.py" record --prefix "$prefix" \
        --seconds 8 --out "$work/$name.device.jsonl" &
    local a=$!
    sleep 1
    PYTHONPATH="$repo/python" in_side consumer "$python" "$here/measure.py" forge "$@" --count 40 \
        || echo "   (the consumer could not publish)"
    wait "$a"
    echo "   forged radio frames received on the device: $("$python" "$here/measure.py" forged "$work/$name.device.jsonl")"
}
for acl in with without; do
    if [ $acl = without ]; then
        kill "$device_tunnel"; wait "$device_tunnel" 2>/dev/null || true
        start_device_tunnel "$work/device/zenoh-open.json5"
        sleep 6
    fi
    echo "== forged radio frames from the consumer's tunnel (iceoryx2 publisher), device $acl its access rule"
    forge "forged-iceoryx2-$acl-acl" --prefix "$prefix"
    echo "== forged radio frames put on the tunnel's key (plain zenoh session), device $acl its access rule"
    forge "forged-zenoh-$acl-acl" --zenoh "tcp/$device_ip:7447"
done
