"""Check a main-job run over a real bus: its candump -L capture, read back
with python-can's CanutilsLogReader, must hold the whole CANopen conversation
of a master with four CiA 402 drives, and its summary.json must meet the
homing/calibration bounds of the issue.

    python check_mainjob.py RUN_DIR      # RUN_DIR holds bus.candump, summary.json
    python check_mainjob.py RUN_DIR --decoded DECODED.txt

With --decoded, the output of `gateway decode RUN_DIR/bus.candump` is checked
too: it must name every frame of the capture (as many decoded frames as
python-can read, no bad line, nothing unknown) and show the boot-ups, SDOs,
SYNC, the PDOs of all four nodes with decoded fields, and the heartbeats.
"""
import argparse
import collections
import json
import pathlib
import sys

import can

NODES = (1, 2, 3, 4)


def main(run_dir: pathlib.Path, decoded: "pathlib.Path | None") -> int:
    failures = []

    def expect(cond, what):
        print(("ok   " if cond else "FAIL ") + what)
        if not cond:
            failures.append(what)

    msgs = list(can.CanutilsLogReader(str(run_dir / "bus.candump")))
    expect(len(msgs) > 1000, f"capture holds {len(msgs)} frames")
    by_id = collections.Counter(m.arbitration_id for m in msgs)
    boot = {m.arbitration_id - 0x700 for m in msgs
            if 0x701 <= m.arbitration_id <= 0x704 and bytes(m.data) == b"\x00"}
    expect(boot == set(NODES), f"boot-up of nodes {sorted(boot)}")
    hb_oper = {m.arbitration_id - 0x700 for m in msgs
               if 0x701 <= m.arbitration_id <= 0x704 and bytes(m.data) == b"\x05"}
    expect(hb_oper == set(NODES), f"heartbeats in Operational of nodes {sorted(hb_oper)}")
    for n in NODES:
        expect(by_id[0x600 + n] > 5 and by_id[0x580 + n] > 5,
               f"node {n}: SDO configuration ({by_id[0x600 + n]} requests, {by_id[0x580 + n]} responses)")
        # 0x1600/0x1A00 mapping writes: SDO download of index 0x16xx or 0x1Axx.
        maps = [m for m in msgs if m.arbitration_id == 0x600 + n and len(m.data) == 8
                and (m.data[0] & 0xE0) == 0x20 and m.data[2] in (0x16, 0x1A)]
        expect(len(maps) >= 3, f"node {n}: {len(maps)} PDO mapping writes by SDO")
        for base, name in ((0x180, "TPDO1"), (0x200, "RPDO1")):
            expect(by_id[base + n] > 500, f"node {n}: {by_id[base + n]} {name} frames")
        # TPDO2 is event-driven (gateway/config/default.toml): at least one
        # per 100 ms event timer (50 SYNCs) on most of the captured cycles, at
        # most one per 10 ms inhibit time (5 SYNCs).
        syncs = by_id[0x080]
        tpdo2 = by_id[0x280 + n]
        expect(syncs / 100 <= tpdo2 <= syncs / 5 + 10,
               f"node {n}: {tpdo2} TPDO2 frames for {syncs} SYNCs (event-driven: {syncs // 100}..{syncs // 5 + 10})")
    expect(by_id[0x080] > 500, f"{by_id[0x080]} SYNC frames")
    expect(any(m.arbitration_id == 0 and len(m.data) == 2 and m.data[0] == 0x01 for m in msgs),
           "NMT start")
    # Kernel receive timestamps are taken per CPU: frames sent by different
    # processes may be stamped out of order (seen under qemu's software
    # emulation: 297 inversions in 177k frames, the largest 8.3 ms); more than
    # 50 ms would be a broken log.
    stamps = [m.timestamp for m in msgs]
    back = [a - b for a, b in zip(stamps, stamps[1:]) if b < a]
    expect(not back or max(back) < 0.05,
           f"timestamps in order within 50 ms ({len(back)} inversions, largest {max(back, default=0) * 1e6:.0f} us)")
    # candump can fall behind under emulation (a first capture kept 85 % of
    # the TPDOs): the capture must hold most of the cycles.
    syncs = by_id[0x080]
    share = min(by_id[0x180 + n] for n in NODES) / max(syncs, 1)
    expect(share >= 0.5, f"TPDO1 of every node on {share:.0%} of the captured SYNCs (at least 50 %)")

    if decoded is not None:
        check_decoded(decoded.read_text(), len(msgs), expect)

    s = json.loads((run_dir / "summary.json").read_text())
    expect(s["homing"]["success"] is True, "homing.success")
    expect(s["calibration"]["success"] is True, "calibration.success")
    for i, (o, r) in enumerate(zip(s["calibration"]["origin_error_counts"],
                                   s["calibration"]["reference_error_counts"])):
        expect(abs(o) <= abs(r) + 1.0, f"drive {i + 1}: origin error {o:.2f} <= |{r:.2f}| + 1 counts")
    ret = s["verification"]["return_error_mm"]
    expect(ret <= 0.2, f"verification.return_error_mm {ret:.3f} <= 0.2")
    print(f"{len(failures)} failed")
    return 1 if failures else 0


def check_decoded(text, frames, expect):
    """The `gateway decode` output of the same capture."""
    lines = text.splitlines()
    summary = next((l for l in lines if l.startswith("summary: ")), "")
    expect(summary.startswith(f"summary: {frames} frames, 0 bad lines"),
           f"gateway decode: {summary!r} (python-can read {frames} frames)")
    frame_lines = [l for l in lines if l.startswith("(")]
    expect(len(frame_lines) == frames, f"gateway decode: {len(frame_lines)} decoded lines")
    odd = [l for l in frame_lines if " unknown " in l or " invalid (" in l or "not understood" in l
           or "the mapping has" in l]
    expect(not odd, f"gateway decode: every frame named ({len(odd)} unknown/invalid/raw, e.g. {odd[:1]})")

    def count(needle):
        return sum(needle in l for l in frame_lines)

    expect(count("NMT start all nodes") >= 1, "gateway decode: NMT start all nodes")
    expect(count(" SYNC") > 500, f"gateway decode: {count(' SYNC')} SYNC")
    syncs = count(" SYNC")
    for n in NODES:
        for needle, least in ((f"boot-up node {n}", 1),
                              (f"heartbeat node {n}: operational", 1),
                              (f"SDO client->server node {n}: read identity 0x1018:0x01", 1),
                              (f"SDO client->server node {n}: write TPDO mapping 0x1A00:0x01", 1),
                              (f"SDO server->client node {n}: write ", 5),
                              (f"TPDO1 node {n}: position ", 500),
                              (f"TPDO2 node {n}: statusword 0x", syncs // 100),
                              (f"RPDO1 node {n}: controlword 0x", 500)):
            c = count(needle)
            expect(c >= least, f"gateway decode: {c} x {needle!r}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir", type=pathlib.Path)
    ap.add_argument("--decoded", type=pathlib.Path)
    a = ap.parse_args()
    sys.exit(main(a.run_dir, a.decoded))
