"""Check a main-job run over a real bus: its candump -L capture, read back
with python-can's CanutilsLogReader, must hold the whole CANopen conversation
of a master with four CiA 402 drives, and its summary.json must meet the
homing/calibration bounds of the issue.

    python check_mainjob.py RUN_DIR      # RUN_DIR holds bus.candump, summary.json
"""
import collections
import json
import pathlib
import sys

import can

NODES = (1, 2, 3, 4)


def main(run_dir: pathlib.Path) -> int:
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
        for base, name in ((0x180, "TPDO1"), (0x280, "TPDO2"), (0x200, "RPDO1")):
            expect(by_id[base + n] > 500, f"node {n}: {by_id[base + n]} {name} frames")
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


if __name__ == "__main__":
    sys.exit(main(pathlib.Path(sys.argv[1])))
