"""The summary of a campaign (mhwarp.campaign): a row per run with its observables, each
observable over the seeds of each (S_Hb, sigma3), the Mohr-Coulomb strength fits per S_Hb,
written as campaign.md and campaign.h5 with the figures campaign_stress_strain.png and
campaign_strength.png."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .biaxial.analysis import run_observables
from .biaxial.ensemble import mohr_coulomb_fit, secant_angle, spread
from .io.files import atomic_file
from .plotting import have_matplotlib, pyplot

# the observables of a campaign's summary, each reported over the seeds (name, unit, scale
# to the unit of the tables, format)
OBSERVABLES = (("peak_q", "MPa", 1e-6, ".3f"), ("axial_strain_at_peak", "%", 100.0, ".2f"),
               ("q_at_10", "MPa", 1e-6, ".3f"), ("q_at_15", "MPa", 1e-6, ".3f"),
               ("q_10_to_15", "MPa", 1e-6, ".3f"), ("residual_q", "MPa", 1e-6, ".3f"),
               ("max_dilatancy", "1", 1.0, ".3f"),
               ("broken_tension_final", "bonds", 1.0, ".0f"), ("broken_compression_final", "bonds", 1.0, ".0f"),
               ("broken_shear_final", "bonds", 1.0, ".0f"), ("broken_rolling_final", "bonds", 1.0, ".0f"))


def run_rows(out, tasks, summaries):
    """One row per run: its settings, status and observables (run_observables of its
    results.h5 records; NaN for a failed run)."""
    import h5py  # lazy: h5py takes 0.2 s to import

    rows = []
    for name, overrides in tasks.items():
        s = summaries.get(name)
        row = {"name": name, "S_Hb": overrides["bonding_saturation"], "sigma3": overrides["confining_stress"],
               "seed": overrides["seed"], "status": "ok" if s else "failed",
               "void_ratio": (s or {}).get("consolidation", {}).get("void_ratio", np.nan),
               "bonds": (s or {}).get("bonding", {}).get("bond_count", 0),
               "seconds": (s or {}).get("total_seconds", np.nan), "sigma1_at_peak": np.nan,
               "sigma3_at_peak": np.nan, **{key: np.nan for key, *_ in OBSERVABLES}}
        if s:
            with h5py.File(Path(out) / name / "results.h5", "r") as f:
                group = f["observables"]
                records = {key: list(group[key]["value"][()]) for key in group}
            row.update(run_observables(records))
            row["curve"] = {key: np.asarray(records[key]) for key in ("axial_strain", "q", "volumetric_strain")}
        rows.append(row)
    return rows


def group_stats(rows):
    """{(S_Hb, sigma3): {observable: spread over the seeds' runs that finished}}."""
    groups = {}
    for row in rows:
        groups.setdefault((row["S_Hb"], row["sigma3"]), []).append(row)
    return {key: {"seeds": [r["seed"] for r in runs if r["status"] == "ok"],
                  **{obs: spread([r[obs] for r in runs if r["status"] == "ok"]) for obs, *_ in OBSERVABLES}}
            for key, runs in groups.items()}


def strength_stats(rows, pore_filling):
    """Per S_Hb: the Mohr-Coulomb fit of each seed over the pressures, their spread, the
    pooled fit of every peak state with its standard errors (mhwarp.biaxial.ensemble), and
    the secant angle per pressure."""
    strength = []
    for saturation in sorted({row["S_Hb"] for row in rows}):
        ok = [row for row in rows if row["S_Hb"] == saturation and row["status"] == "ok"]
        shp = max(pore_filling[row["name"]] for row in rows if row["S_Hb"] == saturation)
        # S_H = S_Hb + S_Hp also without bonds: the paper's unbonded specimens hold S_Hp = 26 %
        entry = {"S_Hb": saturation, "S_H": saturation + shp, "per_seed": {},
                 "pooled": None, "secant": {}}
        for seed in sorted({row["seed"] for row in ok}):
            states = [row for row in ok if row["seed"] == seed]
            if len({row["sigma3"] for row in states}) >= 2:
                try:
                    entry["per_seed"][seed] = mohr_coulomb_fit([r["sigma3_at_peak"] for r in states],
                                                               [r["sigma1_at_peak"] for r in states])
                except ValueError:
                    pass
        entry["cohesion"] = spread([f["cohesion"] for f in entry["per_seed"].values()])
        entry["friction_angle"] = spread([f["friction_angle"] for f in entry["per_seed"].values()])
        if len({row["sigma3"] for row in ok}) >= 2:
            try:
                entry["pooled"] = mohr_coulomb_fit([r["sigma3_at_peak"] for r in ok], [r["sigma1_at_peak"] for r in ok])
            except ValueError:
                pass
        for pressure in sorted({row["sigma3"] for row in ok}):
            entry["secant"][pressure] = spread([secant_angle(r["sigma3_at_peak"], r["sigma1_at_peak"])
                                                for r in ok if r["sigma3"] == pressure])
        strength.append(entry)
    return strength


def spread_text(s, scale=1.0, spec=".3f"):
    """'mean +- std [min, max]', or 'value (one specimen)'."""
    if not s["n"]:
        return "-"
    if s["n"] == 1:
        return f"{s['mean'] * scale:{spec}} (one specimen)"
    return (f"{s['mean'] * scale:{spec}} +- {s['std'] * scale:{spec}} [{s['min'] * scale:{spec}}, "
            f"{s['max'] * scale:{spec}}]")


def write_summary(out, tasks, summaries, failures, seconds, pore_filling):
    """campaign.md and campaign.h5 (every run, every observable over the seeds of each
    (S_Hb, sigma3), the strength fits) and the figures; ``pore_filling``: S_Hp of each run."""
    import h5py  # lazy: h5py takes 0.2 s to import

    rows = run_rows(out, tasks, summaries)
    groups = group_stats(rows)
    strength = strength_stats(rows, pore_filling)
    seeds = sorted({row["seed"] for row in rows})
    lines = [f"Specimens: {len(seeds)} per (S_Hb, sigma3), seeds {', '.join(map(str, seeds))}"
             + (" (one specimen: no spread over seeds; `--seeds K` gives it)" if len(seeds) == 1 else "")
             + ". Spreads are mean +- sample standard deviation [min, max] over the seeds.", "",
             "| run | S_Hb | sigma3 [MPa] | seed | status | void ratio | bonds | peak q [MPa] | eps_a at peak | "
             "q(10%) [MPa] | q(15%) [MPa] | residual q [MPa] | max dilatancy | seconds |", "|" + "---|" * 14]
    for row in rows:
        lines.append(f"| {row['name']} | {row['S_Hb']:.2f} | {row['sigma3'] / 1e6:g} | {row['seed']} | "
                     f"{row['status']} | {row['void_ratio']:.4f} | {row['bonds']} | {row['peak_q'] / 1e6:.3f} | "
                     f"{row['axial_strain_at_peak']:.2%} | {row['q_at_10'] / 1e6:.3f} | {row['q_at_15'] / 1e6:.3f} | "
                     f"{row['residual_q'] / 1e6:.3f} | {row['max_dilatancy']:.3f} | {row['seconds']:.0f} |")
    lines += ["", "Over the seeds, per (S_Hb, sigma3):", "",
              "| S_Hb | sigma3 [MPa] | n | " + " | ".join(f"{key} [{unit}]" for key, unit, *_ in OBSERVABLES) + " |",
              "|" + "---|" * (3 + len(OBSERVABLES))]
    for (saturation, pressure), g in groups.items():
        lines.append(f"| {saturation:.2f} | {pressure / 1e6:g} | {len(g['seeds'])} | " + " | ".join(
            spread_text(g[key], scale, spec) for key, _, scale, spec in OBSERVABLES) + " |")
    lines += ["", "Strength: Mohr-Coulomb over the pressures of each seed (mean +- std over the seeds), the pooled fit "
              "of every peak state (+- its standard error: least squares, delta method), and the secant angle "
              "asin(q / (sigma1 + sigma3)) at each pressure (c = 0):", "",
              "| S_Hb | S_H | c per seed [MPa] | phi per seed [deg] | pooled c [MPa] | pooled phi [deg] | "
              "secant phi [deg] by sigma3 |", "|---|---|---|---|---|---|---|"]
    for e in strength:
        p = e["pooled"]
        pooled = ("- | -" if p is None else f"{p['cohesion'] / 1e6:.3f} +- {p['se_cohesion'] / 1e6:.3f} | "
                  f"{p['friction_angle']:.2f} +- {p['se_friction_angle']:.2f}")
        secant = "; ".join(f"{pressure / 1e6:g} MPa: {spread_text(v, 1.0, '.2f')}"
                           for pressure, v in e["secant"].items())
        lines.append(f"| {e['S_Hb']:.2f} | {e['S_H']:.2f} | {spread_text(e['cohesion'], 1e-6)} | "
                     f"{spread_text(e['friction_angle'], 1.0, '.2f')} | {pooled} | {secant or '-'} |")
    if failures:
        lines += ["", "Failed runs:"] + [f"- {name}: {why}" for name, why in failures.items()]
    lines += ["", f"Wall time of the campaign: {seconds:.0f} s."]
    table = "\n".join(lines) + "\n"
    with atomic_file(out / "campaign.md") as tmp:
        tmp.write_text(table)
    spread_fields = ("n", "mean", "std", "min", "max")
    with atomic_file(out / "campaign.h5") as tmp:
        with h5py.File(tmp, "w") as f:
            dtype = [("name", "S64"), ("S_Hb", "f8"), ("sigma3", "f8"), ("seed", "i8"), ("ok", "i1"),
                     *[(key, "f8") for key, *_ in OBSERVABLES], ("sigma1_at_peak", "f8"), ("sigma3_at_peak", "f8"),
                     ("void_ratio", "f8"), ("bonds", "i8"), ("seconds", "f8")]
            data = np.array([(r["name"], r["S_Hb"], r["sigma3"], r["seed"], r["status"] == "ok",
                              *[r[key] for key, *_ in OBSERVABLES], r["sigma1_at_peak"], r["sigma3_at_peak"],
                              r["void_ratio"], r["bonds"], r["seconds"]) for r in rows], dtype=dtype)
            d = f.create_dataset("runs", data=data)
            d.attrs["units"] = ("sigma3, sigma*_at_peak, q's in Pa; strains and dilatancy 1; broken_* bonds; "
                                "seconds s")
            dtype = [("S_Hb", "f8"), ("sigma3", "f8")] + [(f"{key}_{stat}", "f8") for key, *_ in OBSERVABLES
                                                          for stat in spread_fields]
            d = f.create_dataset("over_seeds", data=np.array(
                [(sat, p, *[g[key][stat] for key, *_ in OBSERVABLES for stat in spread_fields])
                 for (sat, p), g in groups.items()], dtype=dtype))
            d.attrs["meaning"] = ("per (S_Hb, sigma3): n, mean, sample standard deviation (ddof 1; NaN with one "
                                  "specimen), min and max over the seeds of each observable (units as in /runs)")
            nan = float("nan")
            g = f.create_dataset("strength", data=np.array(
                [(e["S_Hb"], e["S_H"], *((nan,) * 4 if e["pooled"] is None else
                  (e["pooled"]["cohesion"], e["pooled"]["se_cohesion"], e["pooled"]["friction_angle"],
                   e["pooled"]["se_friction_angle"])),
                  e["cohesion"]["n"], e["cohesion"]["mean"], e["cohesion"]["std"], e["friction_angle"]["mean"],
                  e["friction_angle"]["std"]) for e in strength],
                dtype=[("S_Hb", "f8"), ("S_H", "f8"), ("cohesion", "f8"), ("se_cohesion", "f8"),
                       ("friction_angle", "f8"), ("se_friction_angle", "f8"), ("seeds_fitted", "i8"),
                       ("cohesion_mean", "f8"), ("cohesion_std", "f8"), ("friction_angle_mean", "f8"),
                       ("friction_angle_std", "f8")]))
            g.attrs["units"] = "cohesion Pa, friction_angle degrees"
            g.attrs["meaning"] = ("cohesion, friction_angle: the pooled Mohr-Coulomb fit of every peak state of the "
                                  "S_Hb, with standard errors (least squares, delta method); *_mean, *_std: over "
                                  "the fits of each seed")
            f.create_dataset("strength_per_seed", data=np.array(
                [(e["S_Hb"], seed, fit["cohesion"], fit["friction_angle"]) for e in strength
                 for seed, fit in e["per_seed"].items()],
                dtype=[("S_Hb", "f8"), ("seed", "i8"), ("cohesion", "f8"), ("friction_angle", "f8")]))
            f.create_dataset("secant_angle", data=np.array(
                [(e["S_Hb"], p, *[v[stat] for stat in spread_fields])
                 for e in strength for p, v in e["secant"].items()],
                dtype=[("S_Hb", "f8"), ("sigma3", "f8")] + [(stat, "f8") for stat in spread_fields])).attrs[
                "units"] = "sigma3 Pa; angles degrees (asin(q / (sigma1 + sigma3)) at the peak)"
            f.attrs["failures"] = json.dumps(failures)
            f.attrs["seconds"] = seconds
            f.attrs["seeds"] = np.array(seeds, dtype=np.int64)
    plot_campaign(out, rows, strength)
    return table


def plot_campaign(out, rows, strength):
    """campaign_stress_strain.png (at 1 MPa, else the middle pressure: each S_Hb's seeds thin,
    their mean thick with +- 1 std shaded) and campaign_strength.png (c and phi against S_H:
    the pooled fit with 2 standard errors, each seed's fit as a dot)."""
    if not have_matplotlib():
        return
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6, 7), sharex=True)
    pressures = sorted({row["sigma3"] for row in rows})
    reference = 1.0e6 if 1.0e6 in pressures else pressures[len(pressures) // 2]
    for i, saturation in enumerate(sorted({row["S_Hb"] for row in rows})):
        runs = [r for r in rows if r["S_Hb"] == saturation and r["sigma3"] == reference and "curve" in r]
        if not runs:
            continue
        top = min(r["curve"]["axial_strain"][-1] for r in runs)
        grid = np.linspace(0.0, top, 200)
        for ax, key, scale in ((ax1, "q", 1e-6), (ax2, "volumetric_strain", 100.0)):
            curves = np.array([np.interp(grid, r["curve"]["axial_strain"], r["curve"][key]) for r in runs]) * scale
            for r in runs if len(runs) > 1 else []:
                ax.plot(100 * r["curve"]["axial_strain"], r["curve"][key] * scale, color=f"C{i}", lw=0.4, alpha=0.5)
            label = f"S_Hb = {saturation:.0%}" + (f" (mean of {len(runs)})" if len(runs) > 1 else "")
            ax.plot(100 * grid, curves.mean(axis=0), color=f"C{i}", lw=1.4, label=label if ax is ax1 else None)
            if len(runs) > 1:
                std = curves.std(axis=0, ddof=1)
                ax.fill_between(100 * grid, curves.mean(axis=0) - std, curves.mean(axis=0) + std, color=f"C{i}",
                                alpha=0.15, lw=0)
    ax1.set_ylabel("q [MPa]")
    ax1.set_title(f"sigma3 = {reference / 1e6:g} MPa" + (" (band: +- 1 std over seeds)" if
                                                        len({r['seed'] for r in rows}) > 1 else ""))
    ax1.legend(fontsize=8)
    ax2.set_ylabel("volumetric strain [%] (contraction +)")
    ax2.set_xlabel("axial strain [%]")
    fig.tight_layout()
    with atomic_file(out / "campaign_stress_strain.png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for e in strength:
        x = 100 * e["S_H"]
        for fit in e["per_seed"].values():
            ax.plot(x, fit["cohesion"] / 1e6, ".", color="0.6")
            ax2.plot(x, fit["friction_angle"], ".", color="0.6")
        if e["pooled"] is not None:
            p = e["pooled"]
            ax.errorbar(x, p["cohesion"] / 1e6, yerr=2 * np.nan_to_num(p["se_cohesion"]) / 1e6, fmt="o", color="C0",
                        capsize=4)
            ax2.errorbar(x, p["friction_angle"], yerr=2 * np.nan_to_num(p["se_friction_angle"]), fmt="s",
                         color="C1", capsize=4)
    ax.set_xlabel("hydrate saturation S_H [%]")
    ax.set_ylabel("cohesion c [MPa]")
    ax2.set_xlabel("hydrate saturation S_H [%]")
    ax2.set_ylabel("friction angle phi [deg]")
    ax.set_title("pooled fit +- 2 SE; dots: each seed", fontsize=9)
    for a in (ax, ax2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_file(out / "campaign_strength.png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
