"""Compare `gateway eds show --format json` with python canopen's reading of
the same EDS (canopen.import_od): for every entry either knows, the index,
sub-index, name, data type, access type and default value as written.

Two differences are conventions, each recognised narrowly and reported as
explained, not as a disagreement:
- compact arrays (CompactSubObj=n): the gateway follows CiA 306-1 §4.5.2.3
  (sub-index 0 "NrOfObjects", UNSIGNED8, ro, default n; sub-indices 1..=n,
  named by [XXXXName] or <name><sub-index>); python canopen makes sub-index
  0 "Number of entries" (rw, no default) and sub-index 1 only (plus the
  [XXXXName] ones), named as the object;
- data types above 0x1B (defined in the file, CiA 301 §7.4.7): the gateway
  keeps the code as written, python canopen reads an unknown one as DOMAIN.

Usage: eds_compare.py EDS JSON
Prints the counts, the explained differences and each disagreement; exits
1 when there is a disagreement.
"""
import json
import sys

import canopen
from canopen import objectdictionary as odm


def python_entries(path):
    od = canopen.import_od(path)
    out = {}
    for obj in od.values():
        if isinstance(obj, odm.ODVariable):
            out[(obj.index, obj.subindex)] = obj
        else:
            for var in obj.values():
                out[(var.index, var.subindex)] = var
    return out


def compact_arrays(path):
    """The indices of the compact arrays of the file (CompactSubObj), read
    with python's configparser as canopen does."""
    from configparser import RawConfigParser

    p = RawConfigParser(inline_comment_prefixes=(";",))
    p.optionxform = str.lower
    p.read(path)
    return {
        int(s, 16)
        for s in p.sections()
        if len(s) == 4 and p.has_option(s, "compactsubobj")
    }


def main() -> int:
    eds_path, json_path = sys.argv[1], sys.argv[2]
    ours = {(e["index"], e["subindex"]): e for e in json.load(open(json_path))}
    theirs = python_entries(eds_path)
    compact = compact_arrays(eds_path)
    problems = []
    explained = []
    for key in sorted(set(ours) | set(theirs)):
        where = f"{key[0]:04X}:{key[1]:02X}"
        if key[0] in compact:
            o, t = ours.get(key), theirs.get(key)
            if key[1] == 0 and o and t and o["name"] == "NrOfObjects" and t.name == "Number of entries":
                explained.append(f"{where}: compact array's sub-index 0")
                continue
            if key[1] >= 1 and o and (t is None or t.name == o["name"] or o["name"].startswith(t.name)):
                if t is None or (o["data_type"], o["access_type"]) == (t.data_type, t.access_type):
                    explained.append(f"{where}: compact array's sub-index {key[1]}")
                    continue
        o, t = ours.get(key), theirs.get(key)
        if o and t and o["data_type"] > 0x1B and t.data_type == 0x0F:
            if (o["name"], o["access_type"]) == (t.name, t.access_type):
                explained.append(f"{where}: data type {o['data_type']:#x} defined in the file")
                continue
        if key not in theirs:
            problems.append(f"{where}: only gateway has it ({ours[key]['name']!r})")
            continue
        if key not in ours:
            problems.append(f"{where}: only python canopen has it ({theirs[key].name!r})")
            continue
        o, t = ours[key], theirs[key]
        for field, a, b in [
            ("name", o["name"], t.name),
            ("data_type", o["data_type"], t.data_type),
            ("access_type", o["access_type"], t.access_type),
            ("default", o["default"], getattr(t, "default_raw", None)),
        ]:
            if a != b:
                problems.append(f"{where} {field}: gateway {a!r}, python canopen {b!r}")
    both = len(set(ours) & set(theirs))
    print(
        f"eds_compare: {eds_path}: {both} entries in both (gateway {len(ours)}, "
        f"python canopen {len(theirs)}), {len(explained)} explained differences, "
        f"{len(problems)} disagreements (canopen {canopen.__version__})"
    )
    for e in explained:
        print(f"  explained: {e}")
    for p in problems:
        print(f"  {p}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
