# Sourced by tools/net-bench.sh and tools/tunnel-bench.sh (root):
#   netns_pair A B VETH_A VETH_B NET   makes namespaces A and B joined by a
# veth pair, NET.1/30 in A and NET.2/30 in B, links and loopbacks up.
netns_pair() {
  local a=$1 b=$2 va=$3 vb=$4 net=$5
  ip netns add "$a"; ip netns add "$b"
  ip link add "$va" type veth peer name "$vb"
  ip link set "$va" netns "$a"; ip link set "$vb" netns "$b"
  ip -n "$a" addr add "$net.1/30" dev "$va"; ip -n "$b" addr add "$net.2/30" dev "$vb"
  for n in "$a:$va" "$b:$vb"; do ip -n "${n%%:*}" link set "${n#*:}" up; ip -n "${n%%:*}" link set lo up; done
}
