"""Check pcapng captures, as tshark reads them, against a candump -L log.

    python check_pcapng.py BUS.candump PREFIX [PREFIX ...]

Each PREFIX names two tshark outputs (`-T fields -E separator='|'` with
frame.time_epoch, can.id, can.len, data.data, _ws.col.Info):
PREFIX.data.tshark (payload as bytes) and PREFIX.canopen.tshark (the CANopen
dissector's names). Every capture must hold every frame of the log (read by
python-can's CanutilsLogReader), in order, with the same identifier, length,
data and timestamp to the microsecond, and tshark must name the NMT, SDO,
SYNC, PDO and heartbeat frames of a bring-up.
"""
import collections
import pathlib
import sys

import can


def main(log, prefixes):
    failures = []

    def expect(cond, what):
        print(("ok   " if cond else "FAIL ") + what)
        if not cond:
            failures.append(what)

    msgs = list(can.CanutilsLogReader(log))
    expect(len(msgs) > 100, f"candump log holds {len(msgs)} frames")
    for prefix in prefixes:
        name = pathlib.Path(prefix).name
        data = [l.split("|") for l in pathlib.Path(prefix + ".data.tshark").read_text().splitlines()]
        named = [l.split("|") for l in pathlib.Path(prefix + ".canopen.tshark").read_text().splitlines()]
        expect(len(data) == len(msgs) and len(named) == len(msgs),
               f"{name}: tshark read {len(data)} / {len(named)} packets for {len(msgs)} frames")
        bad = []
        for i, (m, row) in enumerate(zip(msgs, data)):
            t, cid, length, payload = row[0], row[1], row[2], row[3]
            want = (round(m.timestamp * 1e6), m.arbitration_id, m.dlc, bytes(m.data).hex())
            got = (round(float(t) * 1e6), int(cid, 0), int(length or 0), payload.replace(":", ""))
            if want != got:
                bad.append((i, want, got))
        expect(not bad, f"{name}: every packet's time, identifier, length and data as in the log"
               + (f" ({len(bad)} differ, first {bad[0]})" if bad else ""))
        info = collections.Counter()
        for row in named:
            text = row[4] if len(row) > 4 else ""
            for needle in ("NMT: Start remote node", "NMT: Reset communication", "Boot-up",
                           "NMT Error Control: Operational", "Default-SDO (rx)", "Default-SDO (tx)",
                           "SYNC", "PDO1 (tx)", "PDO2 (tx)", "PDO1 (rx)"):
                if needle in text:
                    info[needle] += 1
        ids = collections.Counter(m.arbitration_id for m in msgs)
        for needle, want in (("NMT: Start remote node", 1),
                             ("NMT: Reset communication", 4),
                             ("Boot-up", 4),
                             ("NMT Error Control: Operational", 4),
                             ("Default-SDO (rx)", sum(ids[0x600 + n] for n in range(1, 5))),
                             ("Default-SDO (tx)", sum(ids[0x580 + n] for n in range(1, 5))),
                             ("SYNC", ids[0x80]),
                             ("PDO1 (tx)", sum(ids[0x180 + n] for n in range(1, 5))),
                             ("PDO2 (tx)", sum(ids[0x280 + n] for n in range(1, 5))),
                             ("PDO1 (rx)", sum(ids[0x200 + n] for n in range(1, 5)))):
            expect(info[needle] >= want and info[needle] > 0,
                   f"{name}: tshark names {info[needle]} x {needle!r} (the log: at least {want})")
    print(f"{len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    sys.exit(main(sys.argv[1], sys.argv[2:]))
