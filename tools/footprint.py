#!/usr/bin/env python3
"""The code a lockstep tick runs: distinct instructions, cache lines and bytes.

Reads a callgrind output written with `--dump-instr=yes` and counts the
instructions executed at least THRESHOLD times (default: half the ticks, so
code that runs once a tick counts and set-up code does not), the 64-byte
cache lines they sit in, and how they split over functions:

    cargo build --release --example lockstep_ticks
    valgrind --tool=callgrind --dump-instr=yes --callgrind-out-file=cg.out \\
        --toggle-collect='*lockstep_as*' target/release/examples/lockstep_ticks off paper
    tools/footprint.py cg.out 5000

A tick that runs most of its code once is served by the CPU's
decoded-instruction cache only as far as that code fits in it.
"""

import collections
import re
import sys


def main() -> int:
    if len(sys.argv) < 3:
        print("usage: footprint.py CALLGRIND_OUT TICKS [THRESHOLD]", file=sys.stderr)
        return 2
    path, ticks = sys.argv[1], int(sys.argv[2])
    threshold = int(sys.argv[3]) if len(sys.argv) > 3 else max(1, ticks // 2)
    counts: dict[int, int] = {}
    owner: dict[int, str] = {}
    names: dict[str, str] = {}
    function = "?"
    addr = 0
    after_call = False
    position = re.compile(r"^(0x[0-9a-f]+|[+-]\d+|\*)$")
    with open(path, encoding="utf-8", errors="replace") as f:
        header = True
        for line in f:
            if header and line.startswith("positions:") and "instr" not in line:
                print(f"{path}: written without --dump-instr=yes", file=sys.stderr)
                return 2
            if line.startswith("fn="):
                header = False
                m = re.match(r"^fn=\((\d+)\)(?: (.*))?", line.rstrip("\n"))
                if m:
                    if m.group(2):
                        names[m.group(1)] = m.group(2)
                    function = names.get(m.group(1), m.group(1))
                continue
            if line.startswith("cfn="):
                # A callee's name may first appear here.
                m = re.match(r"^cfn=\((\d+)\) (.*)", line.rstrip("\n"))
                if m:
                    names[m.group(1)] = m.group(2)
                continue
            if line.startswith("calls="):
                # The next cost line is the call's inclusive cost.
                after_call = True
                continue
            parts = line.split()
            if len(parts) < 3 or not position.match(parts[0]):
                continue
            p = parts[0]
            if p.startswith("0x"):
                addr = int(p, 16)
            elif p[0] in "+-":
                addr += int(p)
            if after_call:
                after_call = False
                continue
            counts[addr] = counts.get(addr, 0) + int(parts[-1])
            owner[addr] = function
    total = sum(counts.values())
    hot = [a for a, c in counts.items() if c >= threshold]
    lines = {a // 64 for a in hot}
    covered = sum(counts[a] for a in hot)
    print(f"{total} instructions executed, {total / ticks:.0f} a tick")
    print(
        f"{len(hot)} distinct instructions executed >= {threshold} times "
        f"({covered / total:.1%} of those executed), in {len(lines)} cache lines "
        f"({len(lines) * 64} bytes)"
    )
    distinct = collections.Counter(owner[a] for a in hot)
    executed = collections.Counter()
    for a in hot:
        executed[owner[a]] += counts[a]
    print(f"{'distinct':>9} {'a tick':>8}  function")
    for name, n in distinct.most_common(12):
        print(f"{n:9d} {executed[name] / ticks:8.0f}  {name[:100]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
