#!/usr/bin/env python3
"""Markdown tables of a tracking evaluation (the table.tsv of
scripts/track-eval.sh): per controller row, the mean over the seeds and the
range (min-max) of every metric, then per seed the MPC rows against the fair
projected PI (RMS error and energy), and the targets of the evidence.

    scripts/eval-table.py out/track-eval/table.tsv [--title TEXT]

Every number comes from the summaries, i.e. from the truth log at every SYNC.
Several sessions of one seed may be merged (later lines win per seed and row).
"""
import argparse
import csv
import statistics

COLUMNS = [
    ("rms_error_mm", "RMS (mm)", 3),
    ("max_error_mm", "max (mm)", 3),
    ("contour_rms_error_mm", "contour RMS (mm)", 3),
    ("phi_rms_error_mrad", "φ RMS (mrad)", 2),
    ("energy_nm2s", "energy (N²m²s)", 4),
    ("antagonism_share", "antagonism", 4),
    ("peak_torque_nm", "peak torque (N·m)", 3),
    ("solve_time_us_p50", "step p50 (µs)", 0),
    ("solve_time_us_p99", "step p99 (µs)", 0),
    ("rest_ripple_um", "rest ripple (µm)", 1),
    ("fallback_cycles", "fallbacks", 0),
]


def fmt(v, d):
    return f"{v:.{d}f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("table", nargs="+")
    ap.add_argument("--title", default="")
    a = ap.parse_args()
    data = {}  # (seed, row) -> dict
    order = []
    world = set()
    for path in a.table:
        with open(path) as f:
            for r in csv.DictReader(f, delimiter="\t"):
                if r["seed"] == "seed":
                    continue  # a header of a later session
                key = (int(r["seed"]), r["row"])
                data[key] = r
                world.add(r["world"])
                if r["row"] not in order:
                    order.append(r["row"])
    seeds = sorted({s for s, _ in data})
    if a.title:
        print(f"### {a.title}\n")
    print(f"World: {', '.join(sorted(world))}; seeds {seeds[0]}–{seeds[-1]} ({len(seeds)}). "
          "Mean over the seeds, range below it.\n")
    print("| row | " + " | ".join(c[1] for c in COLUMNS) + " |")
    print("|---|" + "---:|" * len(COLUMNS))
    for row in order:
        cells = []
        for key, _, d in COLUMNS:
            vals = [float(data[(s, row)][key]) for s in seeds if (s, row) in data]
            vals = [v for v in vals if v == v]
            if not vals:
                cells.append("–")
                continue
            cells.append(f"{fmt(statistics.mean(vals), d)}<br>{fmt(min(vals), d)}–{fmt(max(vals), d)}")
        print(f"| `{row}` | " + " | ".join(cells) + " |")
    print()
    fair = "pi_projected"
    mpcs = [r for r in order if r.startswith("mpc")]
    if fair in order and mpcs:
        print(f"Per seed: RMS error (mm) and energy (N²m²s) of the MPC rows against `{fair}`.\n")
        print("| seed | " + " | ".join(f"`{r}` RMS / energy" for r in mpcs + [fair]) + " |")
        print("|---:|" + "---:|" * (len(mpcs) + 1))
        for s in seeds:
            cells = []
            for r in mpcs + [fair]:
                x = data.get((s, r))
                cells.append("–" if x is None else
                             f"{float(x['rms_error_mm']):.3f} / {float(x['energy_nm2s']):.4f}")
            print(f"| {s} | " + " | ".join(cells) + " |")
        print()
        for r in mpcs:
            both = [s for s in seeds if (s, r) in data and (s, fair) in data]
            rms_wins = sum(float(data[(s, r)]["rms_error_mm"]) < float(data[(s, fair)]["rms_error_mm"]) for s in both)
            en_wins = sum(float(data[(s, r)]["energy_nm2s"]) < float(data[(s, fair)]["energy_nm2s"]) for s in both)
            rms_ok = sum(float(data[(s, r)]["rms_error_mm"]) <= 0.1 for s in both)
            max_ok = sum(float(data[(s, r)]["max_error_mm"]) <= 0.3 for s in both)
            print(f"- `{r}`: RMS below `{fair}` on {rms_wins}/{len(both)} seeds, energy below on "
                  f"{en_wins}/{len(both)}; RMS ≤ 0.1 mm on {rms_ok}/{len(both)}, max ≤ 0.3 mm on {max_ok}/{len(both)}.")
        print()


if __name__ == "__main__":
    main()
