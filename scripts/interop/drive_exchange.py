"""Exchange frames with one simulated CiA 402 drive (a `drive-sim drive`
process) through python-can: SDO reads of 0x1000 and the identity 0x1018:1..4
(CiA 301 §7.5.2.1, §7.5.2.26), an SDO abort for a missing object, then
0x1017 producer heartbeat time := 100 ms and its heartbeats on 0x700 + node
(CiA 301 §7.2.8.3.2), and 0x1017 := 0 again. Exits non-zero on any mismatch.

    python drive_exchange.py --interface socketcan --channel vcan0 --node 1
    python drive_exchange.py --interface socketcand --host 127.0.0.1 --port 29536 --channel can0 --node 1

The first form is what scripts/vcan-guest.sh runs over the kernel's vcan0;
the second runs the same exchange over the project's hub.
"""
import argparse
import struct
import sys
import time

import can

DEVICE_TYPE = 0x00020192  # CiA 402 servo drive


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--interface", required=True)
    ap.add_argument("--channel", required=True)
    ap.add_argument("--host")
    ap.add_argument("--port", type=int)
    ap.add_argument("--node", type=int, default=1)
    a = ap.parse_args()
    kw = {"interface": a.interface, "channel": a.channel}
    if a.interface == "socketcand":
        kw.update(host=a.host, port=a.port)
    failures = []

    def expect(cond, what):
        print(("ok   " if cond else "FAIL ") + what)
        if not cond:
            failures.append(what)

    node = a.node
    with can.Bus(**kw) as bus:
        def request(data):
            bus.send(can.Message(arbitration_id=0x600 + node, data=bytes(data), is_extended_id=False))
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                m = bus.recv(timeout=max(0.0, deadline - time.monotonic()))
                if m is not None and m.arbitration_id == 0x580 + node and len(m.data) == 8:
                    return bytes(m.data)
            return None

        def upload(index, sub):
            r = request([0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0])
            if r is None:
                return None, "no answer"
            if r[0] == 0x80:
                return None, f"abort 0x{struct.unpack('<I', r[4:8])[0]:08X}"
            if r[0] & 0xE2 != 0x42 or r[1:4] != bytes([index & 0xFF, index >> 8, sub]):
                return None, f"unexpected response {r.hex()}"
            n = 4 - ((r[0] >> 2) & 3) if r[0] & 1 else 4
            return int.from_bytes(r[4:4 + n], "little"), None

        def download_u16(index, sub, value):
            r = request([0x2B, index & 0xFF, index >> 8, sub] + list(struct.pack("<H", value)) + [0, 0])
            return r is not None and r[0] == 0x60 and r[1:4] == bytes([index & 0xFF, index >> 8, sub])

        dt, err = upload(0x1000, 0)
        expect(dt == DEVICE_TYPE, f"node {node}: 0x1000 device type {dt if dt is None else hex(dt)} {err or ''}")
        ident = []
        for sub in range(1, 5):
            v, err = upload(0x1018, sub)
            ident.append(v)
            expect(v is not None, f"node {node}: 0x1018:{sub} = {v if v is None else hex(v)} {err or ''}")
        expect(ident[3] == node, f"node {node}: serial number {ident[3]} is the node-ID (drive-sim's serial base 1)")
        v, err = upload(0x2999, 0)
        expect(err == "abort 0x06020000", f"node {node}: 0x2999 refused with {err}")

        expect(download_u16(0x1017, 0, 100), f"node {node}: 0x1017 := 100 ms confirmed")
        beats = []
        deadline = time.monotonic() + 1.2
        while time.monotonic() < deadline:
            m = bus.recv(timeout=0.1)
            if m is not None and m.arbitration_id == 0x700 + node and len(m.data) == 1:
                beats.append((m.timestamp, m.data[0]))
        expect(len(beats) >= 8, f"node {node}: {len(beats)} heartbeats in 1.2 s")
        expect(all(s == 0x7F for _, s in beats), f"node {node}: heartbeat state pre-operational (0x7F)")
        if len(beats) >= 3:
            gaps = [b[0] - a[0] for a, b in zip(beats, beats[1:])]
            mean = sum(gaps) / len(gaps)
            # Wide bounds: under software emulation (qemu TCG) processes stall.
            expect(0.07 <= mean <= 0.15, f"node {node}: heartbeat period {mean * 1000:.1f} ms (100 ms)")
        expect(download_u16(0x1017, 0, 0), f"node {node}: 0x1017 := 0 again")
    print(f"{len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
