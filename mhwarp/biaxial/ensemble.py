"""Statistics over replicate specimens: the spread of an observable over seeds, the
Mohr-Coulomb fit with standard errors, the secant friction angle, and the judgement of a
numerical setting by the change of an ensemble mean against its standard error.

Conventions (docs/numerics.md, docs/validation.md): ``std`` is the sample standard
deviation (ddof 1) over the specimens, ``sem`` = std / sqrt(n) the standard error of the
mean; with one specimen both are NaN, never 0."""

from __future__ import annotations

import math

import numpy as np


def spread(values):
    """{n, mean, std, sem, min, max} of the finite ``values`` (NaN where undefined)."""
    x = np.asarray([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return {"n": 0, "mean": math.nan, "std": math.nan, "sem": math.nan, "min": math.nan, "max": math.nan}
    std = float(np.std(x, ddof=1)) if n > 1 else math.nan
    return {"n": n, "mean": float(x.mean()), "std": std, "sem": std / math.sqrt(n) if n > 1 else math.nan,
            "min": float(x.min()), "max": float(x.max())}


def secant_angle(sigma3, sigma1):
    """Secant friction angle [deg] of one peak state with the cohesion forced to 0:
    sin(phi_sec) = (s1 - s3) / (s1 + s3)."""
    return math.degrees(math.asin((sigma1 - sigma3) / (sigma1 + sigma3)))


def mohr_coulomb_fit(sigma3, sigma1):
    """Cohesion c [Pa] and friction angle phi [deg] from peak states, with standard errors.

    Least squares of t = (s1 - s3)/2 against s = (s1 + s3)/2 with t = a + b s, a = c cos(phi),
    b = sin(phi). The standard errors of a and b are those of ordinary least squares (the
    residual variance over n - 2 degrees of freedom), carried to phi = asin(b) and
    c = a / sqrt(1 - b^2) to first order (delta method, with the covariance of a and b).
    With two states (no degree of freedom left) the errors are NaN. Returns a dict
    {cohesion, friction_angle, se_cohesion, se_friction_angle, points}."""
    sigma3, sigma1 = np.asarray(sigma3, float), np.asarray(sigma1, float)
    keep = np.isfinite(sigma3) & np.isfinite(sigma1)
    sigma3, sigma1 = sigma3[keep], sigma1[keep]
    n = sigma3.size
    if n < 2 or np.ptp(sigma3 + sigma1) == 0.0:
        raise ValueError("Mohr-Coulomb needs peak states at two or more confining pressures")
    s, t = 0.5 * (sigma1 + sigma3), 0.5 * (sigma1 - sigma3)
    s_mean = s.mean()
    sxx = float(((s - s_mean) ** 2).sum())
    b = float(((s - s_mean) * (t - t.mean())).sum() / sxx)
    a = float(t.mean() - b * s_mean)
    if not -1.0 < b < 1.0:
        raise ValueError(f"the peak states give sin(phi) = {b:.3f}, outside (-1, 1)")
    root = math.sqrt(1.0 - b * b)
    fit = {"cohesion": a / root, "friction_angle": math.degrees(math.asin(b)), "points": int(n),
           "se_cohesion": math.nan, "se_friction_angle": math.nan}
    if n > 2:
        variance = float(((t - a - b * s) ** 2).sum()) / (n - 2)
        var_b = variance / sxx
        var_a = variance * (1.0 / n + s_mean**2 / sxx)
        cov_ab = -s_mean * variance / sxx
        dc_da, dc_db = 1.0 / root, a * b / root**3
        var_c = dc_da**2 * var_a + dc_db**2 * var_b + 2.0 * dc_da * dc_db * cov_ab
        fit["se_cohesion"] = math.sqrt(max(var_c, 0.0))
        fit["se_friction_angle"] = math.degrees(math.sqrt(var_b) / root)
    return fit


def mean_difference(values, references, paired):
    """The change of the ensemble mean from ``references`` to ``values`` and its standard
    error: paired (the same specimens under two settings, matched by key of the two dicts
    {seed: value}): mean and sem of the differences; else the difference of the two means
    with sqrt(sem_a^2 + sem_b^2). Returns {delta, se, n, reference_mean} (se NaN with one
    pair or one specimen a side)."""
    if paired:
        common = sorted(set(values) & set(references))
        d = spread([values[k] - references[k] for k in common])
        ref = spread([references[k] for k in common])
        return {"delta": d["mean"], "se": d["sem"], "n": d["n"], "reference_mean": ref["mean"]}
    a, r = spread(values.values()), spread(references.values())
    se = math.sqrt(a["sem"] ** 2 + r["sem"] ** 2) if a["n"] > 1 and r["n"] > 1 else math.nan
    return {"delta": a["mean"] - r["mean"], "se": se, "n": min(a["n"], r["n"]), "reference_mean": r["mean"]}


def judge(delta, se, tolerance, n):
    """Whether a relative change ``delta`` with standard error ``se`` (both relative) meets
    ``tolerance`` at ``n`` specimens: 'converged' when |delta| + 2 se < tolerance (the change
    is below the tolerance with about 95 % confidence), 'not converged' when |delta| - 2 se >
    tolerance, else 'not resolved'. Returns (verdict, seeds needed to resolve it: n scaled
    by (2 se / (tolerance - |delta|))^2, the se shrinking as 1/sqrt(n); None when resolved or
    when it cannot be estimated)."""
    if not (math.isfinite(delta) and math.isfinite(se)):
        return "not resolved", None
    margin = abs(abs(delta) - tolerance)
    if abs(delta) + 2.0 * se < tolerance:
        return "converged", None
    if abs(delta) - 2.0 * se > tolerance:
        return "not converged", None
    if margin == 0.0:
        return "not resolved", None
    return "not resolved", int(math.ceil(n * (2.0 * se / margin) ** 2))
