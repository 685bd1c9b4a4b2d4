"""Re-import a DCF written by `gateway dcf export` with python canopen
(canopen.import_od) and compare every configured value with what bring-up
wrote, as the run's summary.json records it (drives[i].bringup.planned_writes:
the last write of each object; 0x1010/0x1011 are commands and not in a DCF).

Each ParameterValue must come back as the variable's `.value`, equal to the
written bytes decoded by the variable's data type; REAL32/REAL64 values are
written as IEEE 754 bit patterns (protocol::dcf), which python canopen keeps
as `.value_raw` only, so those are decoded from it and counted apart.

Usage: dcf_check.py DCF SUMMARY NODE
Exits 1 on any disagreement.
"""
import json
import struct
import sys

import canopen
from canopen.objectdictionary import datatypes as dt


def written(summary_path, node):
    s = json.load(open(summary_path))
    drive = next(d for d in s["drives"] if d["node"] == node)
    out = {}
    for w in drive["bringup"]["planned_writes"]:
        if w["index"] in (0x1010, 0x1011):
            continue
        out[(w["index"], w["sub"])] = bytes.fromhex(w["data"])
    return out


def decode(var, raw):
    """The value of little-endian bytes as python canopen's variable types it."""
    if var.data_type == dt.VISIBLE_STRING:
        return raw.decode("utf-8", "replace")
    if var.data_type in (dt.OCTET_STRING, dt.DOMAIN):
        return raw
    if var.data_type == dt.REAL32:
        return struct.unpack("<f", raw)[0]
    if var.data_type == dt.REAL64:
        return struct.unpack("<d", raw)[0]
    signed = var.data_type in (dt.INTEGER8, dt.INTEGER16, dt.INTEGER32, dt.INTEGER64)
    return int.from_bytes(raw, "little", signed=signed)


def main() -> int:
    dcf, summary, node = sys.argv[1], sys.argv[2], int(sys.argv[3])
    od = canopen.import_od(dcf)
    problems = []
    reals = 0
    values = written(summary, node)
    for (index, sub), raw in sorted(values.items()):
        where = f"{index:04X}:{sub:02X}"
        try:
            obj = od[index]
            var = obj if sub == 0 and not hasattr(obj, "subindices") else obj[sub]
        except KeyError:
            problems.append(f"{where}: not in the re-imported DCF")
            continue
        want = decode(var, raw)
        got = var.value
        if var.data_type in (dt.REAL32, dt.REAL64) and got is None and var.value_raw:
            bits = int(var.value_raw, 0)
            fmt = "<f" if var.data_type == dt.REAL32 else "<d"
            size = 4 if var.data_type == dt.REAL32 else 8
            got = struct.unpack(fmt, bits.to_bytes(size, "little"))[0]
            reals += 1
        if got != want:
            problems.append(f"{where} {var.name}: written {want!r}, the DCF gives {got!r}")
    nid = od.node_id
    if nid != node:
        problems.append(f"[DeviceComissioning] NodeID: {nid!r}, expected {node}")
    print(
        f"dcf_check: {dcf}: {len(values)} configured values compared, "
        f"{len(problems)} disagreements ({reals} REAL values read from their bit pattern; "
        f"node-ID {nid}, bit rate {od.bitrate}; canopen {canopen.__version__})"
    )
    for p in problems:
        print(f"  {p}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
