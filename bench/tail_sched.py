#!/usr/bin/env python3
"""Where a pre-woken loop's slow cycles went: cycles.csv of a `kairos demo --prewake --out DIR`
against the scheduler's record of the same run (docs/tails.md).

    perf sched record -k CLOCK_MONOTONIC -o sched.data -- \
        kairos demo --prewake --no-baseline --speed 1 --t-end 50 --out DIR
    python3 bench/tail_sched.py DIR sched.data [--over-us 60] [--json]

or, without perf's own reader on the CPUs during the run, tracefs (bench/tail_trace.sh DIR
runs the demo so and writes DIR/sched.txt, which this reads the same way).

cycles.csv stamps each cycle on CLOCK_MONOTONIC (sample published, command published, command
applied); `-k CLOCK_MONOTONIC` (tracefs: trace_clock mono) puts the records on the same clock. For every cycle slower
than --over-us, the slower hop's consumer (the controller for sample -> command, the actuator
for command -> apply; their pids are in demo.json) is followed through the hop:

  cpu taken     it was runnable but off its CPU (it had yielded or was preempted) while other
                tasks ran there; the one that ran longest is named
  asleep        it was sleeping when the message came (its wake-up came late, or its spin ran
                out and it waited on the event) until it was woken
  on cpu        it was on its CPU the whole hop (or off it for less than a fifth of it) with
                no other task there: the guest did not take the time - the hypervisor did (the
                vCPU was not running: steal) or the work itself was slow (cold caches)
"""

import argparse
import csv
import json
import re
import subprocess
import sys
from collections import Counter, defaultdict

# perf script's lines and tracefs's (which have the irq flags between CPU and time).
SWITCH = re.compile(
    r"\[(\d+)\]\s+(?:\S+\s+)?([\d.]+):\s+(?:sched:)?sched_switch:\s+prev_comm=(.*?) prev_pid=(\d+) .*?"
    r"prev_state=(\S+) ==> next_comm=(.*?) next_pid=(\d+)"
)


def switches(sched_data):
    """(time ns, cpu, prev comm, prev pid, prev state, next comm, next pid) in time order, from
    a perf.data file (read with `perf script`) or a tracefs `trace` dump (text)."""
    with open(sched_data, "rb") as f:
        perf = f.read(8).startswith(b"PERFILE")
    if perf:
        out = subprocess.run(
            ["perf", "script", "-i", sched_data, "-F", "cpu,time,event,trace", "--ns"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    else:
        out = open(sched_data, errors="replace").read()
    rows = []
    for line in out.splitlines():
        m = SWITCH.search(line)
        if m:
            cpu, t, pc, pp, ps, nc, np_ = m.groups()
            rows.append((int(round(float(t) * 1e9)), int(cpu), pc, int(pp), ps, nc, int(np_)))
    rows.sort()
    return rows


def slices(rows):
    """Per CPU, the on-CPU slices [(start, end, pid, comm, state it left in)]."""
    per = defaultdict(list)
    current = {}
    for t, cpu, _pc, pp, ps, nc, np_ in rows:
        if cpu in current:
            start, pid, comm = current[cpu]
            per[cpu].append((start, t, pid, comm, ps))
        current[cpu] = (t, np_, nc)
    return per


def classify(per_cpu, pid, t0, t1, names):
    """What `pid` did over [t0, t1]: ('cpu taken', by whom (a role's name from `names`, else
    the task's comm), µs), ('asleep', '', µs) or ('on cpu', '', µs of the hop on its CPU)."""
    mine, others_on_my_cpu = [], Counter()
    left_in = None
    for cpu, sl in per_cpu.items():
        for s, e, p, comm, state in sl:
            if e <= t0 or s >= t1:
                continue
            if p == pid:
                mine.append((max(s, t0), min(e, t1), cpu, state))
    span = t1 - t0
    on = sum(e - s for s, e, _c, _st in mine)
    if span - on < span / 5:
        return "on cpu", "", on / 1e3
    cpus = {c for _s, _e, c, _st in mine} or set(per_cpu)
    # The state it left its CPU in, the last time before or during the hop.
    for cpu in per_cpu:
        for s, e, p, _comm, state in per_cpu[cpu]:
            if p == pid and e <= t1:
                if left_in is None or e > left_in[0]:
                    left_in = (e, state)
    if left_in and left_in[1].startswith("S"):
        return "asleep", "", (span - on) / 1e3
    for cpu in cpus:
        for s, e, p, comm, _state in per_cpu[cpu]:
            if p != pid and e > t0 and s < t1 and p != 0:
                others_on_my_cpu[names.get(p, comm)] += min(e, t1) - max(s, t0)
    who = others_on_my_cpu.most_common(1)
    return "cpu taken", who[0][0] if who else "?", (span - on) / 1e3


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out_dir")
    ap.add_argument("sched_data")
    ap.add_argument("--over-us", type=float, default=60.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    demo = json.load(open(f"{a.out_dir}/demo.json"))["run"]
    pids = demo.get("pids") or {}
    if not pids.get("controller") or not pids.get("actuator"):
        sys.exit("tail_sched: demo.json has no pids (a kairos older than its pids?)")
    cycles = list(csv.DictReader(open(f"{a.out_dir}/cycles.csv")))
    per_cpu = slices(switches(a.sched_data))
    names = {pid: role for role, pid in pids.items() if pid}
    found = []
    for c in cycles:
        ts, tc, ta = int(c["t_sample_ns"]), int(c["t_command_ns"]), int(c["t_apply_ns"])
        if (ta - ts) / 1e3 <= a.over_us or c["kind"] == "event":
            continue
        hop1, hop2 = tc - ts, ta - tc
        role, t0, t1 = ("controller", ts, tc) if hop1 >= hop2 else ("actuator", tc, ta)
        what, who, us = classify(per_cpu, pids[role], t0, t1, names)
        found.append(
            {"seq": int(c["seq"]), "latency_us": (ta - ts) / 1e3, "kind": c["kind"], "slow_hop": role,
             "what": what, "by": who, "us": us}
        )
    n = sum(1 for c in cycles if c["kind"] != "event")
    summary = Counter(f["what"] for f in found)
    by = Counter(f["by"] for f in found if f["what"] == "cpu taken")
    if a.json:
        print(json.dumps({"cycles": n, "over_us": a.over_us, "slow": len(found), "summary": summary,
                          "cpu_taken_by": by, "each": found}))
        return
    print(f"{len(found)} of {n} pre-woken cycles slower than {a.over_us:g} µs")
    for what, k in summary.most_common():
        lat = sorted(f["latency_us"] for f in found if f["what"] == what)
        print(f"  {what:<10} {k:>4}   latency median {lat[len(lat) // 2]:.0f} µs, max {lat[-1]:.0f} µs")
    if by:
        print("  cpu taken by: " + ", ".join(f"{c} ({k})" for c, k in by.most_common()))


if __name__ == "__main__":
    main()
