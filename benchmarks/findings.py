"""The source paper's findings against a campaign (`mhwarp campaign`, any number of seeds):
one row per finding with the project's number, its spread over the seeds, and whether it
is reproduced by the criterion stated in the row.

    python benchmarks/findings.py CAMPAIGN_DIR [--rolling ROLLING_CAMPAIGN_DIR] --name findings-cuda-6000

Reads CAMPAIGN_DIR/campaign.h5 (runs, over_seeds, strength) and writes
benchmarks/results/<name>.{json,md}. Spreads are mean +- sample standard deviation
[min, max] over the seeds of one (S_Hb, sigma3); with one seed the row says "one specimen".
The criteria (the paper gives its findings in words; these are the project's reading):
  1 strain softening with bonds: (peak q - q at 15 %) / peak q > 10 % in every bonded group
  2 peak past ~3 % at high S_H: mean axial strain at the peak >= 2.5 % for S_Hb >= 0.24 at every pressure
  3 residuals coincide: at each pressure the residual q (mean over 10-15 % axial strain) of
    the S_Hb groups differ by less than 10 % of their mean (largest minus smallest group mean)
  4 dilation with bonds: the bonded groups' maximum dilatancy above the unbonded group's
    by more than twice the standard error of the difference, at every pressure
  5 cohesion rises with S_H: pooled c of each S_Hb above the one before by more than twice
    the root sum of their standard errors
  6 phi about 20 deg, changing little: every S_Hb's pooled phi within 20 +- 5 deg and the
    largest minus the smallest below 5 deg
  7 rolling resistance raises phi toward 30 deg and the peak with it: with --rolling, the
    unbonded phi within 30 +- 3 deg and every bonded peak q above the campaign's without
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, commit  # noqa: E402

from mhwarp.biaxial.ensemble import spread  # noqa: E402


def load(folder):
    with h5py.File(Path(folder) / "campaign.h5", "r") as f:
        runs = f["runs"][()]
        strength = f["strength"][()]
        meta = {key: (value.tolist() if hasattr(value, "tolist") else value) for key, value in f.attrs.items()}
    return runs[runs["ok"] == 1], strength, meta


def groups(runs, key):
    """{(S_Hb, sigma3): spread of ``key`` over the seeds}."""
    out = {}
    for saturation in sorted(set(runs["S_Hb"])):
        for pressure in sorted(set(runs["sigma3"])):
            pick = runs[(runs["S_Hb"] == saturation) & (runs["sigma3"] == pressure)]
            if len(pick):
                out[(float(saturation), float(pressure))] = spread(pick[key])
    return out


def text(s, scale=1.0, spec=".2f", unit=""):
    if not s["n"]:
        return "-"
    if s["n"] == 1:
        return f"{s['mean'] * scale:{spec}}{unit} (one specimen)"
    return f"{s['mean'] * scale:{spec}} +- {s['std'] * scale:{spec}}{unit} [{s['min'] * scale:{spec}}, " \
           f"{s['max'] * scale:{spec}}] (n {s['n']})"


def run_records(folder, runs):
    """Per run of ``runs`` (its folder under ``folder``): where and when it ran (the
    provenance of its results.h5) and the share of its bonds broken by the peak (the
    intact-bond record nearest the peak's strain). Runs without a results.h5 are left out."""
    records = {}
    for r in runs:
        name = r["name"].decode() if isinstance(r["name"], bytes) else str(r["name"])
        path = Path(folder) / name / "results.h5"
        if not path.exists():
            continue
        with h5py.File(path, "r") as f:
            prov = {k: str(v) for k, v in f["provenance"].attrs.items()} if "provenance" in f else {}
            obs = f["observables"]
            broken = float("nan")
            if r["bonds"] > 0 and "intact_bonds" in obs:
                strain = obs["axial_strain/value"][()]
                at = int(np.argmin(np.abs(strain - r["axial_strain_at_peak"])))
                broken = 1.0 - float(obs["intact_bonds/value"][at]) / float(r["bonds"])
        records[name] = {"commit": prov.get("git_commit", "?")[:7] + ("+dirty" if prov.get("git_dirty") == "True"
                                                                       else ""),
                         "date": prov.get("date", "?")[:10], "device": prov.get("device", "?"),
                         "host": prov.get("host", "?"), "broken_at_peak": broken}
    return records


def provenance_lines(runs, records):
    """A table of every run: seed, commit (+dirty: uncommitted changes beside it), date, device."""
    lines = ["| run | seed | commit | date | device | host |", "|---|---|---|---|---|---|"]
    for r in runs:
        name = r["name"].decode() if isinstance(r["name"], bytes) else str(r["name"])
        c = records.get(name)
        if c:
            lines.append(f"| {name} | {int(r['seed'])} | {c['commit']} | {c['date']} | {c['device']} | {c['host']} |")
    return lines


def rows_of(runs, strength, rolling=None, records=None):
    saturations = sorted({float(s) for s in runs["S_Hb"]})
    pressures = sorted({float(p) for p in runs["sigma3"]})
    bonded = [s for s in saturations if s > 0]
    rows = []
    soft = {}
    for key in {(float(s), float(p)) for s, p in zip(runs["S_Hb"], runs["sigma3"])}:
        pick = runs[(runs["S_Hb"] == key[0]) & (runs["sigma3"] == key[1])]
        soft[key] = spread((pick["peak_q"] - pick["q_at_15"]) / pick["peak_q"])
    ok = all(soft[(s, p)]["min"] > 0.10 for s in bonded for p in pressures if (s, p) in soft)
    unbonded = [f"{p / 1e6:g} MPa: {text(soft[(0.0, p)], 100, '.0f', ' %')}" for p in pressures if (0.0, p) in soft]
    rows.append({"finding": "1 strain softening at S_H > 26 % (every bonded specimen)",
                 "measured": "; ".join(f"S_Hb {s:.2f} at {p / 1e6:g} MPa: {text(soft[(s, p)], 100, '.0f', ' %')}"
                                       for s in bonded for p in pressures if (s, p) in soft) +
                 (". Unbonded: " + "; ".join(unbonded) if unbonded else ""),
                 "criterion": "(peak - q at 15 %) / peak > 10 % in every bonded run", "reproduced": bool(ok)})
    peak = groups(runs, "axial_strain_at_peak")
    high = [s for s in bonded if s >= 0.24]
    ok = bool(high) and all(peak[(s, p)]["mean"] >= 0.025 for s in high for p in pressures if (s, p) in peak)
    broken = ""
    if records:
        at_peak = {}
        for key in {(float(s), float(p)) for s, p in zip(runs["S_Hb"], runs["sigma3"]) if s > 0}:
            pick = runs[(runs["S_Hb"] == key[0]) & (runs["sigma3"] == key[1])]
            values = [records[n]["broken_at_peak"] for n in (x.decode() if isinstance(x, bytes) else str(x)
                                                             for x in pick["name"]) if n in records]
            if values:
                at_peak[key] = spread(np.asarray(values))
        broken = ". Bonds broken by the peak: " + "; ".join(
            f"S_Hb {s:.2f} at {p / 1e6:g} MPa: {text(at_peak[(s, p)], 100, '.0f', ' %')}"
            for s in bonded for p in pressures if (s, p) in at_peak)
    rows.append({"finding": "2 at higher S_H the peak is mobilised past about 3 % axial strain",
                 "measured": "; ".join(f"S_Hb {s:.2f} at {p / 1e6:g} MPa: {text(peak[(s, p)], 100, '.1f', ' %')}"
                                       for s in saturations for p in pressures if (s, p) in peak) + broken,
                 "criterion": "mean strain at the peak >= 2.5 % for S_Hb >= 0.24 at every pressure",
                 "reproduced": ok})
    q15 = groups(runs, "q_10_to_15")
    parts, ok = [], True
    for p in pressures:
        means = [q15[(s, p)]["mean"] for s in saturations if (s, p) in q15]
        if len(means) < 2 or not all(math.isfinite(m) for m in means):
            ok = False
            continue
        ratio = (max(means) - min(means)) / np.mean(means)
        ok = ok and ratio < 0.10
        parts.append(f"{p / 1e6:g} MPa: " + ", ".join(f"{text(q15[(s, p)], 1e-6, '.3f')}" for s in saturations
                                                      if (s, p) in q15) + f" MPa (range {ratio:.0%} of the mean)")
    # the paper's reason for it: every bond broken by then; the bonds still intact at 15 %
    intact = {}
    for key in {(float(s), float(p)) for s, p in zip(runs["S_Hb"], runs["sigma3"])}:
        pick = runs[(runs["S_Hb"] == key[0]) & (runs["sigma3"] == key[1]) & (runs["bonds"] > 0)]
        if len(pick):
            broken = sum(pick[f"broken_{m}_final"] for m in ("tension", "compression", "shear", "rolling"))
            intact[key] = spread(1.0 - broken / pick["bonds"])
    rows.append({"finding": "3 the residual strength coincides at large strain whatever the saturation",
                 "measured": "q over 10-15 % by S_Hb " + ", ".join(f"{s:.2f}" for s in saturations) + ": " +
                 "; ".join(parts) + ". Bonds still intact at 15 %: " +
                 "; ".join(f"S_Hb {s:.2f} at {p / 1e6:g} MPa: {text(intact[(s, p)], 100, '.0f', ' %')}"
                           for s in bonded for p in pressures if (s, p) in intact),
                 "criterion": "at each pressure the S_Hb means of q over 10-15 % within 10 % of their mean",
                 "reproduced": bool(ok)})
    dil = groups(runs, "max_dilatancy")
    ok = 0.0 in saturations and bool(bonded)
    for s in bonded:
        for p in pressures:
            if (s, p) in dil and (0.0, p) in dil:
                a, b = dil[(s, p)], dil[(0.0, p)]
                se = math.sqrt(np.nan_to_num(a["sem"]) ** 2 + np.nan_to_num(b["sem"]) ** 2)
                ok = ok and a["mean"] - b["mean"] > 2 * se
    rows.append({"finding": "4 shear dilation becomes remarkable with bonds",
                 "measured": "; ".join(f"S_Hb {s:.2f} at {p / 1e6:g} MPa: {text(dil[(s, p)], 1, '.2f')}"
                                       for s in saturations for p in pressures if (s, p) in dil),
                 "criterion": "maximum dilatancy of each bonded group above the unbonded one's by > 2 SE",
                 "reproduced": bool(ok)})
    st = {float(e["S_Hb"]): e for e in strength}
    fits = [st[s] for s in saturations if s in st]
    ok = len(fits) >= 2 and all(
        b["cohesion"] - a["cohesion"] > 2 * math.sqrt(np.nan_to_num(a["se_cohesion"]) ** 2 +
                                                      np.nan_to_num(b["se_cohesion"]) ** 2)
        for a, b in zip(fits, fits[1:]))
    rows.append({"finding": "5 cohesion rises substantially with S_H",
                 "measured": "; ".join(f"S_H {e['S_H']:.2f}: c = {e['cohesion'] / 1e6:.3f} +- "
                                       f"{e['se_cohesion'] / 1e6:.3f} MPa" for e in fits),
                 "criterion": "each S_Hb's pooled c above the one before by > 2 SE (root sum)", "reproduced": bool(ok)})
    phis = [e["friction_angle"] for e in fits]
    ok = bool(phis) and all(abs(phi - 20.0) <= 5.0 for phi in phis) and max(phis) - min(phis) < 5.0
    rows.append({"finding": "6 the friction angle is about 20 deg and changes little with S_H",
                 "measured": "; ".join(f"S_H {e['S_H']:.2f}: phi = {e['friction_angle']:.1f} +- "
                                       f"{e['se_friction_angle']:.1f} deg" for e in fits),
                 "criterion": "every pooled phi within 20 +- 5 deg and their range below 5 deg",
                 "reproduced": bool(ok)})
    if rolling is not None:
        r_runs, r_strength, _ = rolling
        r_st = {float(e["S_Hb"]): e for e in r_strength}
        r_peak, peak_q = groups(r_runs, "peak_q"), groups(runs, "peak_q")
        unbonded = r_st.get(0.0)
        ok = unbonded is not None and abs(unbonded["friction_angle"] - 30.0) <= 3.0 and all(
            r_peak[k]["mean"] > peak_q[k]["mean"] for k in r_peak if k in peak_q and k[0] > 0)
        rows.append({"finding": "7 rolling resistance raises the friction angle toward 30 deg, and the peak with it",
                     "measured": "; ".join(f"S_H {e['S_H']:.2f}: phi = {e['friction_angle']:.1f} +- "
                                           f"{e['se_friction_angle']:.1f} deg" for e in r_st.values()),
                     "criterion": "the unbonded phi within 30 +- 3 deg, every bonded peak above the one without",
                     "reproduced": bool(ok)})
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("campaign")
    parser.add_argument("--rolling", help="a campaign of the same matrix with rolling resistance (finding 7)")
    parser.add_argument("--name", default="findings")
    parser.add_argument("--machine", default="", help="where the campaign ran (card or CPU), for the record")
    parser.add_argument("--results", default=str(RESULTS))
    args = parser.parse_args(argv)
    runs, strength, meta = load(args.campaign)
    rolling = load(args.rolling) if args.rolling else None
    records = run_records(args.campaign, runs)
    rows = rows_of(runs, strength, rolling, records)
    seeds = sorted({int(s) for s in runs["seed"]})
    info = {"campaign": str(args.campaign), "rolling": args.rolling, "machine": args.machine, "commit": commit(),
            "seeds": seeds, "particles": None, "runs": int(len(runs))}
    out = Path(args.results)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.name}.json").write_text(json.dumps({"meta": info, "rows": rows, "runs": records}, indent=1,
                                                      default=str))
    lines = [f"# The paper's findings against {args.campaign}", "",
             f"Machine: {args.machine or 'not given'}; report commit {info['commit']}; {len(runs)} runs, seeds "
             f"{', '.join(map(str, seeds))}.", "", "| finding | measured (mean +- std [min, max] over seeds) | "
             "criterion | reproduced |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['finding']} | {r['measured']} | {r['criterion']} | {'yes' if r['reproduced'] else 'no'} |")
    lines += ["", "Every run (from its results.h5; +dirty: it ran with uncommitted changes beside that commit):", ""]
    lines += provenance_lines(runs, records)
    (out / f"{args.name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
