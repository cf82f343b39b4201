#!/usr/bin/env python
"""Check the seed paper's relative claims (README, Method M12; the paper's Figs. 2-8) on finished experiments.

Reads ``results/<exp>/results.csv`` and the per-point mean/variance EXRs the
harness wrote (``images/<point_id>.exr``) and prints, per figure, the numbers
the claim is about and whether it held. Writes the same as Markdown.

    python scripts/check_claims.py [--root results] [--suffix _quick] [--out results/claims.md]
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from reuse_torch.io import atomic_write_text, read_exr


def points(exp_dir: Path) -> dict[str, dict]:
    """point_id -> {rows, mean RMSE of the indirect image, its stderr, mean time, samples,
    per-pixel variance over seeds of the indirect image (mean over pixels), V, C}."""
    rows = defaultdict(list)
    with open(exp_dir / "results.csv") as f:
        for r in csv.DictReader(f):
            if r["status"] == "ok":
                rows[r["point_id"]].append(r)
    out = {}
    for pid, rs in rows.items():
        # the reuse methods differ in the indirect light; direct light is estimated apart (and alike)
        key = "rmse_indirect" if "rmse_indirect" in rs[0] else "rmse"
        rmse = np.array([float(r[key]) for r in rs])
        layers, _ = read_exr(exp_dir / "images" / f"{pid}.exr")
        var_key = "indirect_variance" if "indirect_variance" in layers else "variance"
        out[pid] = {
            "row": rs[0], "n": len(rs), "rmse": rmse.mean(), "rmse_se": rmse.std(ddof=1) / math.sqrt(len(rs)) if len(rs) > 1 else math.nan,
            "time": np.mean([float(r["time_s"]) for r in rs]), "samples": np.mean([float(r["samples_spent"]) for r in rs]),
            "var": float(layers[var_key].mean()) if var_key in layers else math.nan,
            "V": float(layers["V"].mean()) if "V" in layers else math.nan,
            "C": float(layers["C"].mean()) if "C" in layers else math.nan,
        }
    return out


def find(pts: dict, **want) -> dict:
    """The one point whose CSV row matches ``want`` (values compared as strings)."""
    hits = [p for p in pts.values() if all(str(p["row"].get(k, "")) == str(v) for k, v in want.items())]
    if len(hits) != 1:
        raise KeyError(f"{len(hits)} points match {want}")
    return hits[0]


def fig2(pts) -> list[str]:
    a, b, c = find(pts, mp=1, n=128), find(pts, mp=16, n=128), find(pts, mp=1, n=1024)
    held = 0.5 < a["var"] / (b["var"] + c["var"]) < 2 and b["V"] > b["C"] and c["C"] > c["V"]
    return [f"Var(a) = {a['var']:.3g}, Var(b) + Var(c) = {b['var'] + c['var']:.3g} (ratio {a['var'] / (b['var'] + c['var']):.2f}); "
            f"(b) V/C = {b['V'] / b['C']:.2f}, (c) C/V = {c['C'] / c['V']:.2f}", "held" if held else "not held"]


def fig3(pts) -> list[str]:
    u4, u5 = find(pts, method="ilfr", mp=4), find(pts, method="ilfr", mp=5)
    ad = find(pts, method="adaptive", sampler="covariance")
    held = ad["var"] < u4["var"]
    return [f"variance: adaptive {ad['var']:.3g} vs uniform M=4 {u4['var']:.3g} (x{ad['var'] / u4['var']:.2f}), M=5 {u5['var']:.3g} "
            f"(x{ad['var'] / u5['var']:.2f}); time adaptive {ad['time']:.1f} s, M=4 {u4['time']:.1f} s, M=5 {u5['time']:.1f} s; "
            f"RMSE {ad['rmse']:.4f} / {u4['rmse']:.4f} / {u5['rmse']:.4f}", "held" if held else "not held"]


def fig4(pts) -> list[str]:
    ps = sorted(pts.values(), key=lambda p: int(p["row"]["m1"]))
    times = [p["time"] for p in ps]
    var = [p["var"] for p in ps]
    grows = np.corrcoef(range(len(times)), times)[0, 1] > 0.5
    spread = (max(var) - min(var)) / np.mean(var)
    return [f"M_1 = 1..{len(ps)}: time {', '.join(f'{t:.1f}' for t in times)} s; variance {', '.join(f'{v:.3g}' for v in var)} "
            f"(spread {spread:.0%}); best M_1 = {int(ps[int(np.argmin(var))]['row']['m1'])}",
            "held" if grows and spread < 0.5 else "partly held" if grows or spread < 0.5 else "not held"]


def fig5(pts) -> list[str]:
    names = {"uniform": find(pts, method="ilfr")}
    for s in ("covariance", "geometric", "contrast", "entropy", "sure"):
        names[s] = find(pts, method="adaptive", sampler=s)
    order = sorted(names, key=lambda k: names[k]["rmse"])
    cov, uni = names["covariance"], names["uniform"]
    gap = (uni["rmse"] - cov["rmse"]) / math.hypot(cov["rmse_se"], uni["rmse_se"])  # in standard errors
    text = " < ".join(f"{k} {names[k]['rmse']:.4f}" for k in order)
    text += f" (paper: covariance < geometric < contrast < entropy < SURE = uniform); covariance vs uniform: {gap:+.1f} s.e."
    if gap < 2:
        return [text, "not resolved (within 2 standard errors)" if gap > -2 else "not held"]
    return [text, "held" if order[0] == "covariance" else "partly held: covariance beats uniform"]


def fig6(pts) -> list[str]:
    plain = find(pts, method="ilfr", recursive_passes=0)
    rf = find(pts, method="ilfr", recursive_passes=1)
    ad = find(pts, method="adaptive", recursive_passes=0)
    adrf = find(pts, method="adaptive", recursive_passes=1)
    best = min((plain, rf, ad, adrf), key=lambda p: p["rmse"])
    held = best is ad
    return [f"RMSE plain {plain['rmse']:.4f}, recursive {rf['rmse']:.4f}, adaptive {ad['rmse']:.4f}, adaptive + recursive {adrf['rmse']:.4f}; "
            f"variance plain {plain['var']:.3g}, recursive {rf['var']:.3g}", "held" if held else "not held"]


def seed_errors(exp_dir: Path, metric: str, **want) -> dict[int, float]:
    """seed -> ``metric`` of the finished runs of the one point whose CSV row matches ``want``."""
    with open(exp_dir / "results.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["status"] == "ok"
                and all(str(r.get(k, "")) == str(v) for k, v in want.items())]
    if len({r["point_id"] for r in rows}) != 1:
        raise KeyError(f"{len({r['point_id'] for r in rows})} points match {want}")
    return {int(r["seed"]): float(r[metric]) for r in rows if r.get(metric) not in ("", None)}


def paired(a: dict[int, float], b: dict[int, float]) -> tuple[float, float, float, int]:
    """Paired difference over the common seeds (README, Method M12): (dbar, se_d, z, n), d_s = a_s - b_s."""
    seeds = sorted(set(a) & set(b))
    d = np.array([a[s] - b[s] for s in seeds])
    if len(d) < 2:
        return math.nan, math.nan, math.nan, len(d)
    dbar, se = float(d.mean()), float(d.std(ddof=1) / math.sqrt(len(d)))
    return dbar, se, (dbar / se if se > 0 else math.inf * np.sign(dbar)), len(d)


def _verdict(z: float) -> str:
    return "not resolved" if not abs(z) >= 2 else ("lower" if z > 0 else "higher")


def fig8(exp_dir: Path) -> list[str]:
    """Photon mapping (ppp 1, 2; 512 gather rays) against adaptive ILFR (M = 4): paired over seeds, in the
    contact mask and overall. Held iff ILFR's contact-mask RMSE is lower against both, |z| >= 2."""
    parts, held = [], True
    for metric in ("rmse_indirect_contact", "rmse_indirect"):
        ilfr = seed_errors(exp_dir, metric, method="adaptive", sampler="covariance")
        for ppp in (1, 2):
            pm = seed_errors(exp_dir, metric, method="photon", ppp=float(ppp), gather_sampler="uniform")
            dbar, se, z, n = paired(pm, ilfr)
            parts.append(f"{metric} photon ppp={ppp} - ILFR = {dbar:+.4g} +- {se:.2g} (z {z:+.1f}, n {n}: ILFR "
                         f"{_verdict(z)})")
            if metric == "rmse_indirect_contact":
                held &= z >= 2
    uni = seed_errors(exp_dir, "rmse_indirect_contact", method="photon", ppp=2.0, gather_sampler="uniform")
    cov = seed_errors(exp_dir, "rmse_indirect_contact", method="photon", ppp=2.0, gather_sampler="covariance")
    dbar, se, z, n = paired(uni, cov)
    parts.append(f"ours, H_p-allocated gather rays (ppp=2): uniform - covariance = {dbar:+.4g} +- {se:.2g} in the "
                 f"contact mask (z {z:+.1f}: covariance {_verdict(z)})")
    bias = mean_image_bias(exp_dir)
    if bias:
        with open(exp_dir / "results.csv") as f:
            label = {r["point_id"]: (f"ILFR {r['sampler']}" if r["method"] == "adaptive" else
                                     f"photon ppp={float(r['ppp']):g} {r['gather_sampler']}") for r in csv.DictReader(f)}
        parts.append("seed-mean indirect error, contact mask / outside: " + ", ".join(
            f"{label.get(pid, pid)} {a:+.2g} / {b:+.2g}" for pid, (a, b) in bias.items()))
    return ["; ".join(parts), "held" if held else "not held or not resolved"]


def mean_image_bias(exp_dir: Path) -> dict[str, tuple[float, float]] | None:
    """point_id -> (mean error of the seed-mean indirect image in the contact mask, outside it), or None
    without the per-point EXRs and the cached reference (they are not committed)."""
    import json

    from reuse_torch.harness import load_config
    from reuse_torch.harness.masks import MASK_LAYER
    from reuse_torch.harness.records import attach_masks

    report = json.loads((exp_dir / "report.json").read_text())
    ref_path = exp_dir / report["reference"]["file"]
    images = sorted((exp_dir / "images").glob("*.exr"))
    if not ref_path.is_file() or not images:
        return None
    exp = load_config(Path(report["config"]), quick=report["quick"])
    ref = attach_masks(exp, read_exr(ref_path)[0])
    m, y = ref[MASK_LAYER], ref["indirect"].astype(np.float64)
    out = {}
    for f in images:
        x = read_exr(f)[0]["indirect"].astype(np.float64)
        out[f.stem] = (float((x[m] - y[m]).mean()), float((x[~m] - y[~m]).mean()))
    return out


#: claims checked from results.csv alone (paired over seeds; no per-point images needed)
CSV_CLAIMS = {
    "fig8_photon": ("Fig. 8: adaptive ILFR (M = 4) below photon mapping + final gathering (ppp 1, 2) "
                    "at contacts and corners, comparable time", fig8),
}


CLAIMS = {
    "fig2_variance_split": ("Fig. 2: Var(a) ~ Var(b) + Var(c); (b) variance-term, (c) covariance-term dominated", fig2),
    "fig3_uniform_vs_adaptive": ("Fig. 3: adaptive below uniform at equal samples (M = 4) and equal time (M = 5)", fig3),
    "fig4_m1_sweep": ("Fig. 4: time grows with M_1; variance not monotone, differs little", fig4),
    "fig5_samplers": ("Fig. 5: RMSE order of the samplers at equal budget", fig5),
    "fig6_recursive": ("Fig. 6: adaptive alone lowest RMSE; recursive filtering smooths but adds bias", fig6),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default="results")
    ap.add_argument("--suffix", default="_quick")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    lines = ["| experiment | claim | measured | outcome |", "|---|---|---|---|"]
    missing = []
    checks = [(name, claim, lambda d, c=check: c(points(d)), True) for name, (claim, check) in CLAIMS.items()]
    checks += [(name, claim, check, False) for name, (claim, check) in CSV_CLAIMS.items()]
    for name, claim, evaluate, needs_images in checks:
        exp_dir = Path(args.root) / f"{name}{args.suffix}"
        no_images = needs_images and not any((exp_dir / "images").glob("*.exr"))
        if not (exp_dir / "results.csv").exists() or no_images:
            # the per-point EXRs (mean and variance over seeds) are not committed: the experiment must run here
            quick = " --quick" if args.suffix == "_quick" else ""
            missing.append(f"reuse-torch run configs/{name}.yaml{quick} --out {args.root}")
            lines.append(f"| {name}{args.suffix} | {claim} | not run here | - |")
            continue
        try:
            measured, outcome = evaluate(exp_dir)
        except (KeyError, ValueError) as e:
            measured, outcome = f"cannot evaluate: {e}", "-"
        lines.append(f"| {name}{args.suffix} | {claim} | {measured} | {outcome} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        atomic_write_text(args.out, text)
    if missing:
        print("check_claims: these experiments have no per-point images here (their EXRs are not committed); "
              "run them first:\n  " + "\n  ".join(missing), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
