#!/usr/bin/env python3
"""Python `canopen` as CANopen master against one `drive-sim drive` process
over the socketcand hub . Run by scripts/interop-canopen.sh.

Checks, each fatal: boot-up seen; 0x1000 = 0x00020192 and 0x1018 by SDO;
0x1008 by segmented SDO; abort 0x06020000 for a missing object; 0x1017 set and
heartbeats observed at that period; TPDO1 remapped by SDO and received on
SYNC; the EDS loads; the CiA 402 state machine walked to Operation enabled in
CST mode; the encoder moves when torque is commanded (plant running).
"""
import argparse
import statistics
import sys
import time

import canopen

failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what, flush=True)
    if not cond:
        failures.append(what)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--eds", required=True)
    ap.add_argument("--ready", required=True, help="file to create once connected")
    a = ap.parse_args()

    net = canopen.Network()
    net.connect(interface="socketcand", channel="can0", host="127.0.0.1", port=a.port)
    boot, beats = [], []

    def on_700(cob_id, data, ts):
        (boot if bytes(data) == b"\x00" else beats).append(time.monotonic())

    net.subscribe(0x701, on_700)
    # the hub forwards to a new client only after its join grace (100 ms)
    time.sleep(0.3)
    open(a.ready, "w").close()

    deadline = time.monotonic() + 20
    while not boot and time.monotonic() < deadline:
        time.sleep(0.02)
    check(bool(boot), "boot-up message of node 1")

    node = canopen.RemoteNode(1, a.eds)
    net.add_node(node)
    check(0x6041 in node.object_dictionary and 0x60B8 in node.object_dictionary, "EDS loaded (0x6041, 0x60B8 present)")
    node.sdo.RESPONSE_TIMEOUT = 2.0

    check(node.sdo[0x1000].raw == 0x00020192, "0x1000 device type = 0x00020192")
    ident = [node.sdo[0x1018][i].raw for i in range(1, 5)]
    check(node.sdo[0x1018][0].raw == 4 and ident[1] == 0x402, f"0x1018 identity {[hex(v) for v in ident]}")
    name = node.sdo.upload(0x1008, 0).decode("ascii", "replace")
    check(len(name) > 4 and "CiA 402" in name, f"0x1008 by segmented SDO: {name!r}")

    try:
        node.sdo.upload(0x1234, 0)
        check(False, "abort 0x06020000 for a missing object")
    except canopen.SdoAbortedError as e:
        check(e.code == 0x06020000, f"abort 0x{e.code:08X} for a missing object")

    node.sdo[0x1017].raw = 100
    beats.clear()
    time.sleep(1.05)
    periods = [b - a_ for a_, b in zip(beats, beats[1:])]
    med = statistics.median(periods) if periods else 0
    check(8 <= len(beats) <= 12 and abs(med - 0.1) < 0.02, f"heartbeats at 100 ms: {len(beats)} in 1.05 s, median {med * 1000:.1f} ms")

    # remap TPDO1 to statusword + position actual value, synchronous
    node.tpdo.read()
    node.rpdo.read()
    t = node.tpdo[1]
    t.clear()
    t.add_variable(0x6041)
    t.add_variable(0x6064)
    t.trans_type = 1
    t.enabled = True
    node.tpdo.save()
    check(node.sdo[0x1A00][0].raw == 2 and node.sdo[0x1A00][1].raw == 0x60410010, "TPDO1 remapped by SDO")
    node.nmt.state = "OPERATIONAL"
    time.sleep(0.1)
    # the TPDO can come before wait_for_reception starts waiting (it then
    # waits for the next one): watch the map's reception timestamp instead
    before = t.timestamp
    net.sync.transmit()
    deadline = time.time() + 2.0
    while t.timestamp == before and time.time() < deadline:
        t.wait_for_reception(timeout=0.1)
    got = t.timestamp != before
    check(got and len(t.data) == 6, f"TPDO1 received on SYNC ({bytes(t.data).hex() if t.data else None})")

    # CiA 402: CST, walk to Operation enabled by SDO
    node.sdo[0x6060].raw = 10
    walk = [(0x06, 0x21), (0x07, 0x23), (0x0F, 0x27)]
    for cw, want in walk:
        node.sdo[0x6040].raw = cw
        sw = node.sdo[0x6041].raw
        check(sw & 0x6F == want, f"controlword 0x{cw:04X} -> statusword 0x{sw:04X}")
    check(node.sdo[0x6061].raw == 10, "mode display 10 (CST)")

    # command torque by RPDO1 (controlword + target torque) each SYNC
    r = node.rpdo[1]
    r["Controlword"].raw = 0x0F
    r["Target torque"].raw = 150
    p0 = node.sdo[0x6064].raw
    r.start(0.01)
    net.sync.start(0.01)
    time.sleep(0.4)
    net.sync.stop()
    r["Target torque"].raw = 0
    r.transmit()
    time.sleep(0.05)
    r.stop()
    p1 = node.sdo[0x6064].raw
    sw = node.sdo[0x6041].raw
    check(abs(p1 - p0) > 100, f"encoder moved under torque: {p0} -> {p1} counts")
    check(sw & 0x6F == 0x27, f"still Operation enabled (statusword 0x{sw:04X})")
    node.sdo[0x6040].raw = 0x06
    net.disconnect()
    if failures:
        print(f"{len(failures)} check(s) failed", flush=True)
        sys.exit(1)
    print("canopen interop: all checks passed", flush=True)


if __name__ == "__main__":
    main()
