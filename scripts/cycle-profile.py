#!/usr/bin/env python3
"""Where a simulated run's time goes, process by process.

    scripts/cycle-profile.py [--summary PATH] [--json PATH] -- COMMAND [ARGS...]

Runs COMMAND (for example `scripts/demo.sh 77`) and, every 20 ms until it
ends, reads /proc for every process below it that is one of the project's
binaries (`drive-sim hub`, `plant`, `drive`, `up` and `gateway`): user and
system CPU time (the kernel's per-process accounting, /proc/PID/stat) and the
voluntary and involuntary context switches of all its threads
(/proc/PID/task/*/status). The last reading of each process is its total.

Then it reads the run's summary.json (default: out/demo/summary.json; the
cycle count and wall time of the gateway's run, `run.cycles`,
`run.wall_time_s`) and prints, per role, CPU seconds, CPU µs per SYNC cycle,
its share of the wall time and wake-ups (voluntary switches) per cycle, and
the totals. System time is the kernel working for that process: socket
reads and writes, wake-ups, timers. `--json` writes the same as JSON.

Linux only (/proc). The clock-tick resolution of /proc/PID/stat (10 ms) is
small against runs of tens of seconds.
"""

import argparse
import json
import os
import subprocess
import sys
import time

TICK = os.sysconf("SC_CLK_TCK")


def children_of(root):
    """Every descendant pid of `root` (from /proc's ppid fields)."""
    parent = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        # the command name is in parentheses and may contain spaces
        rest = stat[stat.rfind(")") + 2:].split()
        parent[int(entry)] = int(rest[1])
    found, frontier = set(), {root}
    while frontier:
        nxt = {p for p, pp in parent.items() if pp in frontier and p not in found}
        found |= nxt
        frontier = nxt
    return found


def role(pid):
    """The project's name for the process, or None for anything else."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = [a.decode(errors="replace") for a in f.read().split(b"\0") if a]
    except OSError:
        return None
    if not argv:
        return None
    exe = os.path.basename(argv[0])
    if exe == "gateway":
        return "gateway"
    if exe != "drive-sim" or len(argv) < 2:
        return None
    sub = argv[1]
    if sub == "drive":
        node = next((argv[i + 1] for i, a in enumerate(argv) if a == "--node" and i + 1 < len(argv)), "?")
        return f"drive {node}"
    return sub  # hub, plant, up


def reading(pid):
    """(user s, system s, voluntary, involuntary) of a process, or None."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        rest = stat[stat.rfind(")") + 2:].split()
        # fields 14 and 15 of stat(5): utime, stime (this process, all threads)
        utime, stime = int(rest[11]) / TICK, int(rest[12]) / TICK
        vol = invol = 0
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                with open(f"/proc/{pid}/task/{tid}/status") as f:
                    for line in f:
                        if line.startswith("voluntary_ctxt_switches:"):
                            vol += int(line.split()[1])
                        elif line.startswith("nonvoluntary_ctxt_switches:"):
                            invol += int(line.split()[1])
            except OSError:
                pass
        return utime, stime, vol, invol
    except (OSError, IndexError, ValueError):
        return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--summary", default="out/demo/summary.json")
    ap.add_argument("--json")
    ap.add_argument("--interval", type=float, default=0.02)
    ap.add_argument("command", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    cmd = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not cmd:
        ap.error("no command to run (after --)")
    child = subprocess.Popen(cmd)
    last = {}  # pid -> (role, reading)
    roles = {}
    while child.poll() is None:
        for pid in children_of(child.pid):
            if pid not in roles:
                roles[pid] = role(pid)
            if roles[pid] is None:
                continue
            r = reading(pid)
            if r is not None:
                last[pid] = (roles[pid], r)
        time.sleep(args.interval)
    rc = child.returncode
    try:
        with open(args.summary) as f:
            run = json.load(f).get("run", {})
    except (OSError, ValueError) as e:
        print(f"cycle-profile: {args.summary}: {e}", file=sys.stderr)
        return rc or 1
    cycles, wall = run.get("cycles"), run.get("wall_time_s")
    if not cycles or not wall:
        print(f"cycle-profile: {args.summary} has no run.cycles / run.wall_time_s", file=sys.stderr)
        return rc or 1
    by_role = {}
    for r, (u, s, v, i) in last.values():
        a = by_role.setdefault(r, [0.0, 0.0, 0, 0])
        a[0] += u; a[1] += s; a[2] += v; a[3] += i
    order = sorted(by_role, key=lambda r: (r.startswith("drive"), r))
    rows = []
    for r in order + ["total"]:
        u, s, v, i = by_role[r] if r != "total" else [sum(x[k] for x in by_role.values()) for k in range(4)]
        rows.append({
            "role": r, "user_s": round(u, 2), "system_s": round(s, 2),
            "cpu_us_per_cycle": round((u + s) / cycles * 1e6, 1),
            "user_us_per_cycle": round(u / cycles * 1e6, 1),
            "system_us_per_cycle": round(s / cycles * 1e6, 1),
            "share_of_wall": round((u + s) / wall, 3),
            "wakeups_per_cycle": round(v / cycles, 2),
            "preemptions_per_cycle": round(i / cycles, 2),
        })
    sim = run.get("simulated_time_s") or cycles * run.get("cycle_period_s", 0.002)
    out = {
        "command": cmd, "exit": rc, "cycles": cycles, "wall_time_s": wall,
        "wall_us_per_cycle": round(wall / cycles * 1e6, 1),
        "real_time_factor": round(sim / wall, 2),
        "load_average_1m_at_end": os.getloadavg()[0],
        "processes": rows,
    }
    print(f"\ncycle-profile: {cycles} cycles in {wall:.1f} s: {out['wall_us_per_cycle']} µs a cycle, "
          f"{out['real_time_factor']}x real time (whole processes, start-up and report included)")
    print(f"{'process':<10} {'user s':>7} {'sys s':>7} {'µs/cycle':>9} {'user':>6} {'sys':>6} {'of wall':>8} {'wake/cyc':>9} {'preempt':>8}")
    for x in rows:
        print(f"{x['role']:<10} {x['user_s']:>7.2f} {x['system_s']:>7.2f} {x['cpu_us_per_cycle']:>9.1f} "
              f"{x['user_us_per_cycle']:>6.1f} {x['system_us_per_cycle']:>6.1f} {x['share_of_wall']:>8.2f} "
              f"{x['wakeups_per_cycle']:>9.2f} {x['preemptions_per_cycle']:>8.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return rc


if __name__ == "__main__":
    sys.exit(main())
