#!/usr/bin/env bash
# Edge latency at 1 kHz over a veth pair between two network namespaces:
# a Zenoh edge (armada net-bench, sender in one namespace, receiver in the
# other) next to a local iceoryx2 edge on the sending side, same run.
# Needs root (ip netns). The namespaces are removed on exit.
#   tools/net-bench.sh [TICKS]          # default 10000 (10 s)
set -euo pipefail
cd "$(dirname "$0")/.."
ticks=${1:-10000}
bin=${ARMADA_BIN:-target/release/armada}
[ -x "$bin" ] || cargo build --release -p armada-tools --bin armada
id=$$
a=armada-nba-$id b=armada-nbb-$id va=nba$id vb=nbb$id
cleanup() { ip netns del "$a" 2>/dev/null || true; ip netns del "$b" 2>/dev/null || true; }
trap cleanup EXIT
. tools/netns-pair.sh
netns_pair "$a" "$b" "$va" "$vb" 10.77.1
echo "machine: $(nproc) CPUs, Linux $(uname -r); load before: $(cut -d' ' -f1-3 /proc/loadavg)"
timeout $((ticks / 1000 + 90)) ip netns exec "$a" "$bin" net-bench --role receive --key nb$id \
  --listen tcp/10.77.1.1:7450 --ticks "$ticks" > "target/net-bench-receive.json" &
recv=$!
timeout $((ticks / 1000 + 90)) ip netns exec "$b" "$bin" net-bench --role send --key nb$id \
  --connect tcp/10.77.1.1:7450 --ticks "$ticks" > "target/net-bench-send.json"
wait "$recv"
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "receive (Zenoh over the veth): $(cat target/net-bench-receive.json)"
echo "send (local iceoryx2 edge, sender wake-up): $(cat target/net-bench-send.json)"
