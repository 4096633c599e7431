"""Results of biaxial runs: peak and residual strength, dilatancy, Mohr-Coulomb parameters,
and the plots (matplotlib, imported lazily, Agg backend)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..kernels import BREAK_MODE_NAMES
from ..plotting import MODE_COLOURS, have_matplotlib, pyplot


def summarize_run(records):
    """Peak q [Pa] and the axial strain at the peak, residual q (mean over the last 10 % of
    the axial-strain range), maximum dilatancy -d(eps_v)/d(eps_a) (dilation positive)."""
    if not records.get("axial_strain"):
        return {}
    eps_a = np.asarray(records["axial_strain"])
    q = np.asarray(records["q"])
    eps_v = np.asarray(records["volumetric_strain"])
    peak = int(np.argmax(q))
    late = eps_a >= eps_a[0] + 0.9 * (eps_a[-1] - eps_a[0])
    slopes = dilatancy_slopes(eps_a, eps_v)
    sigma3 = np.asarray(records["sigma3"])
    return {"peak_q": float(q[peak]), "axial_strain_at_peak": float(eps_a[peak]),
            "sigma1_at_peak": float(np.asarray(records["sigma1"])[peak]), "sigma3_at_peak": float(sigma3[peak]),
            "residual_q": float(q[late].mean()), "max_dilatancy": float(-min(slopes)) if slopes else float("nan"),
            "final_volumetric_strain": float(eps_v[-1]), "final_axial_strain": float(eps_a[-1]),
            "softening": float((q[peak] - q[late].mean()) / q[peak]) if q[peak] > 0 else 0.0,
            "broken_bonds_final": float(sum(records.get(f"broken_{m}", [0])[-1] for m in BREAK_MODES)),
            # q still rising at the end: the "peak" is the last record, a lower bound of the specimen's
            "peak_is_last_record": bool(peak == len(q) - 1)}


BREAK_MODES = BREAK_MODE_NAMES[1:]  # the modes a bond breaks in


def dilatancy_slopes(eps_a, eps_v, span=0.005):
    """Least-squares slopes d(eps_v)/d(eps_a) over windows of about ``span`` axial strain,
    one from each record: a window holds w = round(span / h) record spacings' worth of
    strain, h the median spacing of the later half of the records (the regular records:
    the shear's start is recorded more densely, and its extra records must not shrink
    the windows elsewhere); only whole windows. With evenly spaced records, w records."""
    eps_a, eps_v = np.asarray(eps_a, float), np.asarray(eps_v, float)
    if len(eps_a) < 3:
        return []
    later = np.diff(eps_a[len(eps_a) // 2:]) if len(eps_a) >= 6 else np.diff(eps_a)
    h = max(float(np.median(later)) if len(later) else 0.0, 1e-12)
    w = max(3, min(len(eps_a) // 2, int(round(span / h))))
    reach = (w - 0.5) * h  # the strain a window of w evenly spaced records covers, and half a spacing
    slopes = []
    for i in range(len(eps_a)):
        if eps_a[-1] - eps_a[i] < (w - 1.5) * h:
            break  # not a whole window
        stop = int(np.searchsorted(eps_a, eps_a[i] + reach, side="right"))
        if stop - i >= 3:
            slopes.append(np.polyfit(eps_a[i:stop], eps_v[i:stop], 1)[0])
    return slopes


def run_observables(records):
    """The observables a campaign and the convergence study report of one shear record
    (summarize_run's, and): ``q_at_10`` and ``q_at_15`` [Pa], the mean q over axial strains
    of 9.5-10.5 % and 14-15.1 % (NaN when the record does not reach them), ``q_10_to_15``
    the mean over 10-15.1 % (a residual strength less tied to one stick-slip event), and the bonds
    broken by mode at the peak and at the end (``broken_<mode>_at_peak``,
    ``broken_<mode>_final``) and in all modes at the peak (``broken_at_peak``)."""
    s = summarize_run(records)
    if not s:
        return {}
    eps = np.asarray(records["axial_strain"])
    q = np.asarray(records["q"])
    peak = int(np.argmax(q))

    def mean_q(lo, hi):
        window = (eps >= lo) & (eps <= hi)
        return float(q[window].mean()) if window.any() else float("nan")

    s.update(q_at_10=mean_q(0.095, 0.105), q_at_15=mean_q(0.14, 0.151),
             q_10_to_15=mean_q(0.10, 0.151) if eps[-1] >= 0.14 else float("nan"))
    for mode in BREAK_MODES:
        broken = np.asarray(records.get(f"broken_{mode}", np.zeros(len(eps))), dtype=float)
        s[f"broken_{mode}_at_peak"] = float(broken[peak])
        s[f"broken_{mode}_final"] = float(broken[-1])
    s["broken_at_peak"] = sum(s[f"broken_{m}_at_peak"] for m in BREAK_MODES)
    return s


def mohr_coulomb(sigma3, sigma1):
    """Cohesion c [Pa] and friction angle phi [deg] from peak states: least squares of
    t = (s1 - s3)/2 against s = (s1 + s3)/2, t = c cos(phi) + s sin(phi)."""
    sigma3, sigma1 = np.asarray(sigma3, float), np.asarray(sigma1, float)
    if len(sigma3) < 2:
        raise ValueError("Mohr-Coulomb needs peaks at two or more confining pressures")
    s, t = 0.5 * (sigma1 + sigma3), 0.5 * (sigma1 - sigma3)
    slope, intercept = np.polyfit(s, t, 1)
    if not -1.0 < slope < 1.0:
        raise ValueError(f"the peak states give sin(phi) = {slope:.3f}, outside (-1, 1)")
    phi = math.asin(slope)
    return intercept / math.cos(phi), math.degrees(phi)


def plot_run(records, output_dir, title=""):
    """q and volumetric strain against axial strain, and broken bonds by mode."""
    if not records.get("axial_strain") or not have_matplotlib():
        return []
    plt = pyplot()
    out = Path(output_dir)
    eps_a = 100 * np.asarray(records["axial_strain"])
    paths = []
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6, 7), sharex=True)
    ax1.plot(eps_a, np.asarray(records["q"]) / 1e6)
    ax1.set_ylabel("deviator stress q [MPa]")
    ax1.set_title(title)
    ax2.plot(eps_a, 100 * np.asarray(records["volumetric_strain"]))
    ax2.set_ylabel("volumetric strain [%] (contraction +)")
    ax2.set_xlabel("axial strain [%]")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out / "stress_strain.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    for mode in BREAK_MODES:
        ax.plot(eps_a, records.get(f"broken_{mode}", np.zeros_like(eps_a)), label=mode,
                color=MODE_COLOURS[BREAK_MODE_NAMES.index(mode)])
    ax.set_xlabel("axial strain [%]")
    ax.set_ylabel("broken bonds")
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out / "broken_bonds.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths
