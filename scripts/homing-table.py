#!/usr/bin/env python3
"""Per-run table (TSV) of homing, calibration and verification from the
report directories of scripts/homing-campaign.sh or scripts/track-eval.sh:
homing success and time, the origin error's excess over the calibration
data's error per drive (motor side, and leg side with the lost motion), the
return error and the reconstructed start pose's error (verification runs).

    scripts/homing-table.py out/campaign/seed-* > runs.tsv
"""
import json
import os
import sys


def excess(c, key):
    o, r = c.get(key), c.get("reference_error_counts")
    if not (isinstance(o, list) and isinstance(r, list)):
        return float("nan")
    return max(abs(a) - abs(b) for a, b in zip(o, r))


def f(v):
    return f"{v:.4g}" if isinstance(v, (int, float)) else "nan"


print("run\tworld\thoming\thoming_time_s\tcalibration\torigin_excess_motor_counts\t"
      "origin_excess_leg_counts\tverification\treturn_error_mm\tstart_pose_error_mm\tinconsistency_counts")
for d in sys.argv[1:]:
    p = os.path.join(d, "summary.json")
    if not os.path.exists(p):
        print(f"{d}\tno summary")
        continue
    s = json.load(open(p))
    h, c, v = s.get("homing", {}), s.get("calibration", {}), s.get("verification", {})
    print("\t".join([
        os.path.basename(d.rstrip("/")), str(s.get("run", {}).get("world")),
        str(h.get("success")), f(h.get("time_s")), str(c.get("success")),
        f(excess(c, "origin_error_counts")), f(excess(c, "origin_error_leg_counts")),
        str(v.get("success", "not run")), f(v.get("return_error_mm")),
        f(v.get("start_pose_error_mm")), f(v.get("inconsistency_counts")),
    ]))
