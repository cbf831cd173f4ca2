#!/usr/bin/env bash
# Edge latency at 1 kHz over a veth pair between two network namespaces
# through iceoryx2's own Zenoh link tunnel (`iox2 link tunnel zenoh`, one
# process per side), next to the local iceoryx2 edge on the sending side,
# same run; for comparison with tools/net-bench.sh (Armada's gateway).
# Each side has its own iceoryx2 domain; both tunnels run with multicast
# scouting and gossip off and explicit endpoints only. Needs root.
#   tools/tunnel-bench.sh [TICKS] [POLL_MS|reactive] [KILL_AT_S:RESTART_AFTER_S]
# (default 10000, 1, no kill). With the third argument the sending side's
# tunnel is killed with SIGKILL KILL_AT_S seconds into the run and started
# again RESTART_AFTER_S seconds later; the receiver reports its longest
# silence and how many frames came in all.
# The tunnel CLI is installed into target/tunnel-cli on first use:
#   cargo install iceoryx2-integrations-zenoh-link-tunnel-cli --version 0.10.0 --locked
set -euo pipefail
cd "$(dirname "$0")/.."
ticks=${1:-10000}
wake=${2:-1}
kill_spec=${3:-}
bin=${ARMADA_BIN:-target/release/armada}
[ -x "$bin" ] || cargo build --release -p armada-tools --bin armada
tunnel=${IOX2_TUNNEL:-target/tunnel-cli/bin/iox2-link-tunnel-zenoh}
if [ ! -x "$tunnel" ]; then
  cargo install iceoryx2-integrations-zenoh-link-tunnel-cli --version 0.10.0 --locked \
    --root target/tunnel-cli
  tunnel=$(ls target/tunnel-cli/bin/* | head -1)
fi
id=$$
key=tb$id
a=armada-tba-$id b=armada-tbb-$id va=tba$id vb=tbb$id
work=$(mktemp -d /tmp/armada-tunnel-bench-XXXXXX)
pids=()
cleanup() {
  [ -n "${killer:-}" ] && kill "$killer" 2>/dev/null || true
  for p in "${pids[@]}" $(cat "$work/tx.pids" 2>/dev/null); do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  for l in rx tx; do [ -s "$work/$l.log" ] && { echo "tunnel $l log (last lines):"; grep -v "^| The static storage\|Storage {" "$work/$l.log" | tail -25; }; done
  ip netns del "$a" 2>/dev/null || true; ip netns del "$b" 2>/dev/null || true
  rm -rf "$work" "/tmp/iceoryx2/armada-bench-$key" "/tmp/iceoryx2/armada-bench-$key-rx"
  rm -f /dev/shm/iox2_bench_"$key"_* /dev/shm/iox2_bench_"$key"-rx_*
}
trap cleanup EXIT
. tools/netns-pair.sh
netns_pair "$a" "$b" "$va" "$vb" 10.77.2

# One working directory per tunnel: its config/iceoryx2.toml puts it in its
# side's iceoryx2 domain (the domains of `armada net-bench --key $key`).
side() { # name prefix root listen connect
  mkdir -p "$work/$1/config"
  printf '[global]\nprefix = "%s"\nroot-path = "%s"\n' "$2" "$3" > "$work/$1/config/iceoryx2.toml"
  cat > "$work/$1/zenoh.json5" <<JSON
{ mode: "peer",
  listen: { endpoints: [$4] }, connect: { endpoints: [$5] },
  scouting: { multicast: { enabled: false }, gossip: { enabled: false } },
  adminspace: { enabled: false } }
JSON
}
side rx "iox2_bench_${key}-rx_" "/tmp/iceoryx2/armada-bench-$key-rx/" '"tcp/10.77.2.1:7452"' ''
side tx "iox2_bench_${key}_" "/tmp/iceoryx2/armada-bench-$key/" '' '"tcp/10.77.2.1:7452"'
if [ "$wake" = reactive ]; then wake_args=(--reactive); else wake_args=(--poll "$wake"); fi
echo "machine: $(nproc) CPUs, Linux $(uname -r); tunnel wake: $wake; load before: $(cut -d' ' -f1-3 /proc/loadavg)"
abs_tunnel=$(realpath "$tunnel")
(cd "$work/rx" && exec ip netns exec "$a" "$abs_tunnel" --zenoh-config zenoh.json5 "${wake_args[@]}" \
  > "$work/rx.log" 2>&1) & pids+=($!)
start_tx() {
  (cd "$work/tx" && exec ip netns exec "$b" "$abs_tunnel" --zenoh-config zenoh.json5 "${wake_args[@]}" \
    >> "$work/tx.log" 2>&1) &
  echo $! >> "$work/tx.pids"
}
start_tx
sleep 1
if [ -n "$kill_spec" ]; then
  kill_at=${kill_spec%%:*} restart_after=${kill_spec##*:}
  (
    sleep "$kill_at"
    kill -9 "$(tail -1 "$work/tx.pids")"
    echo "sending tunnel killed (SIGKILL) at $(date +%T.%N | cut -c1-12)"
    ls /dev/shm | grep -c "iox2_bench_${key}_" | sed 's/^/  shm entries of the sending domain after the kill: /'
    sleep "$restart_after"
    start_tx
    echo "sending tunnel started again at $(date +%T.%N | cut -c1-12)"
  ) &
  killer=$!
fi
timeout $((ticks / 1000 + 90)) ip netns exec "$a" "$bin" net-bench --role receive --via-tunnel \
  --key "$key" --listen tcp/10.77.2.1:7451 --ticks "$ticks" > "$work/receive.json" &
recv=$!
timeout $((ticks / 1000 + 90)) ip netns exec "$b" "$bin" net-bench --role send --key "$key" \
  --connect tcp/10.77.2.1:7451 --ticks "$ticks" > "$work/send.json"
wait "$recv"
cpu() { # utime + stime of the tunnel processes, ms
  local t=0
  for p in $(pgrep -f "$abs_tunnel" || true); do
    t=$((t + $(awk '{print $14 + $15}' "/proc/$p/stat") * 1000 / $(getconf CLK_TCK)))
  done
  echo "$t"
}
echo "tunnel processes' CPU time: $(cpu) ms over the run"
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "receive (iceoryx2 link tunnel over the veth): $(cat "$work/receive.json")"
echo "send (local iceoryx2 edge, sender wake-up): $(cat "$work/send.json")"
