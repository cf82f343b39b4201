#!/usr/bin/env python
"""Check the seed paper's relative claims (README, Method M12; the paper's Figs. 2-8) on finished experiments.

Every sub-claim is a paired comparison over seeds (the methods of an
experiment share their seeds) on the quantity the claim is about: per-seed
MSE of the indirect layer for error claims, per-pixel variance over seeds
(jackknife over seeds) for variance claims, bias^2 against the reference for
bias claims. Each gets its estimate, standard error and z, and a verdict:
held (z >= 2), not held (z <= -2) or not resolved (README, Method M12).

    python scripts/check_claims.py [--root results] [--suffix _quick] [--out results/claims.md]

Image-based sub-claims need the per-seed EXRs (``runs/*.exr``, not committed):
run the experiment here first; the script names the command.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from reuse_torch.harness.evidence import ExperimentEvidence, PointEvidence, load_experiment
from reuse_torch.io import atomic_write_text
from reuse_torch.stats import (Estimate, bias_variance, combine, fit_inverse_n, jackknife, paired_difference, spearman,
                               verdict)

#: the paper's numbers, quoted beside ours
PAPER = {
    "fig2_variance_split": "Var(a) ~ Var(b) + Var(c); (b) dominated by the variance term, (c) by the covariance term",
    "fig3_uniform_vs_adaptive": "adaptive (M = 4 equivalent) variance below uniform M = 4 and M = 5 (equal time); "
                                "H_p map resembles the variance map",
    "fig3_paper_regime": "as Fig. 3, at the paper's N / (P M_p) (512x512, N = 512)",
    "fig4_m1_sweep": "time grows with M_1; variance not monotone in M_1, differences small; M_1 = 1 chosen",
    "fig5_samplers": "RMSE: covariance < geometric < contrast < entropy < SURE = uniform",
    "fig5_paper_regime": "as Fig. 5, at the paper's N / (P M_p) (512x512, N = 512)",
    "fig6_recursive": "adaptive alone lowest RMSE; recursive filtering lowers variance but adds bias",
    "fig7_aaf": "RMSE adaptive 0.0391 vs uniform M_p = 1 / 1.5 / 2.8: 0.0398 / 0.0397 / 0.0396 (at M_p = 2.8's time)",
    "fig8_photon": "ILFR adaptive removes the corner artifacts of photon reuse at 512 gather rays, comparable time "
                   "(shown in images, no numbers)",
}


def mse(p: PointEvidence) -> dict[int, float]:
    """{seed: MSE of the indirect layer} (rmse_indirect^2; full-image rmse^2 if the method has no indirect layer)."""
    m = p.metric("rmse_indirect") or p.metric("rmse")
    return {s: v * v for s, v in m.items()}


def lower(a: PointEvidence, b: PointEvidence, what: str) -> tuple[str, str]:
    """Sub-claim "a has lower indirect MSE than b": paired per-seed MSE difference b - a, relative to b's MSE."""
    d = paired_difference(mse(a), mse(b))
    rel = d.value / np.mean(list(mse(b).values()))
    return f"{what}: MSE(b) - MSE(a) = {d.text()} ({rel:+.1%} of b)", verdict(d.z)


def pixel_variance(images: np.ndarray) -> float:
    """Mean over pixels and channels of the per-pixel variance over seeds; ``images`` [S, H, W, C]."""
    return float(images.var(axis=0, ddof=1).mean())


def variance_ratio(a: PointEvidence, b: PointEvidence, layer: str = "indirect") -> Estimate:
    """log(Var_b / Var_a) of per-pixel variance over seeds, jackknifed over the common seeds (paired)."""
    seeds = sorted(set(a.rows) & set(b.rows))
    both = np.stack([a.images(layer, seeds), b.images(layer, seeds)], axis=1)  # [S, 2, H, W, C]
    return jackknife(lambda x: math.log(pixel_variance(x[:, 1]) / pixel_variance(x[:, 0])), both)


def ratio_text(e: Estimate) -> str:
    return f"x{math.exp(-e.value):.3f} (log ratio {e.text()})"


def equivalent(e: Estimate, tol: float = math.log(1.25)) -> str:
    """Verdict for "log ratio ~ 0": held if the 2-se interval lies within ±tol, not held if outside it."""
    if not math.isfinite(e.se):
        return "not resolved"
    if abs(e.value) + 2 * e.se <= tol:
        return "held"
    return "not held" if abs(e.value) - 2 * e.se > tol else "not resolved"


def fig2(ev: ExperimentEvidence) -> tuple[list[str], str]:
    """Var(a) ~ Var(b) + Var(c); the split measured from the N-scaling Var(N) = V/N + C per M_p."""
    a, b, c = ev.find(mp=1, n=128), ev.find(mp=16, n=128), ev.find(mp=1, n=1024)
    if not all(p.has_images() for p in ev.points.values()):
        return [f"every sub-claim of Fig. 2 {NEEDS_IMAGES}"], "not resolved"
    seeds = sorted(set(a.rows) & set(b.rows) & set(c.rows))
    abc = np.stack([p.images("indirect", seeds) for p in (a, b, c)], axis=1)
    sum_ratio = jackknife(lambda x: math.log((pixel_variance(x[:, 1]) + pixel_variance(x[:, 2])) / pixel_variance(x[:, 0])), abc)
    lines = [f"(Var(b) + Var(c)) / Var(a) = {math.exp(sum_ratio.value):.3f} (log {sum_ratio.text()}; "
             f"claim: 1 within ±25%)"]
    verdicts = [equivalent(sum_ratio)]
    for mp, n_at, dominant in ((16, 128, "V"), (1, 1024, "C")):
        pts = sorted((p for p in ev.points.values() if p.row.get("mp") == str(mp)), key=lambda p: int(p.row["n"]))
        ns = [int(p.row["n"]) for p in pts]
        if len(ns) < 3:
            lines.append(f"M_p = {mp}: {len(ns)} values of N, the split needs >= 3 (see configs/fig2_variance_split.yaml)")
            verdicts.append("not resolved")
            continue
        stack = np.stack([p.images("indirect", seeds) for p in pts], axis=1)

        def log_v_over_c(x, n_at=n_at, ns=ns):
            coef_v, coef_c = fit_inverse_n(ns, [pixel_variance(x[:, i]) for i in range(len(ns))])
            return math.log(max(coef_v / n_at, 1e-30) / max(coef_c, 1e-30))

        e = jackknife(log_v_over_c, stack)
        sign = 1 if dominant == "V" else -1
        lines.append(f"M_p = {mp}, N = {n_at} (fit over N = {ns}): V/C = {math.exp(e.value):.3g} "
                     f"(log {e.text()}); claim: {dominant} dominates")
        verdicts.append(verdict(sign * e.z))
        pred = next((p for p in pts if int(p.row["n"]) == n_at), None)
        if pred is not None:
            try:
                model = pred.images("predicted_variance").mean(axis=0)
                measured = pred.images("indirect").var(axis=0, ddof=1)
                r = (model / np.maximum(measured, 1e-30))[measured > 0]
                lines.append(f"  model (V_p + C_p)/N_s^2 over measured variance at (M_p, N) = ({mp}, {n_at}): median "
                             f"{np.median(r):.2f}, {np.mean((r > 0.5) & (r < 2)):.0%} of pixels within 2x")
            except KeyError:
                pass
    return lines, combine(verdicts)


#: experiments with sub-claims read from the per-seed images (runs/*.exr, not committed)
IMAGE_CLAIMS = {"fig2_variance_split", "fig3_uniform_vs_adaptive", "fig3_paper_regime", "fig6_recursive", "fig7_aaf"}
NEEDS_IMAGES = "needs the per-seed images runs/*.exr (not committed): run the experiment here"


def from_images(fn, *args):
    """A sub-claim read from per-seed images: ``fn(*args)``, or a note (and no verdict) when they are not here."""
    try:
        return fn(*args)
    except FileNotFoundError:
        return None


def hp_predicts_variance(p: PointEvidence, threshold: float = 0.5) -> tuple[str, str]:
    """Rank correlation of the mean H_p map with the measured indirect variance map, jackknifed; claim rho > threshold."""
    h, ind = p.images("heuristic"), p.images("indirect").mean(axis=-1)  # [S, H, W]: H_p is one channel
    h = h.mean(axis=-1) if h.ndim == ind.ndim + 1 else h
    both = np.stack([h, ind], axis=1)
    e = jackknife(lambda x: spearman(x[:, 0].mean(axis=0), x[:, 1].var(axis=0, ddof=1)), both)
    z = (e.value - threshold) / e.se if e.se > 0 else math.nan
    return (f"H_p map vs measured variance map: Spearman rho = {e.value:.2f} ± {e.se:.2f} "
            f"(claim rho > {threshold}: z = {z:+.1f}, n = {e.n})", verdict(z))


def fig3(ev):
    u4, u5 = ev.find(method="ilfr", mp=4), ev.find(method="ilfr", mp=5)
    ad = ev.find(method="adaptive", sampler="covariance")
    subs = [lower(ad, u4, "adaptive vs uniform M=4 (equal samples)"),
            lower(ad, u5, "adaptive vs uniform M=5 (equal time)")]
    missing = False
    for name, u in (("M=4", u4), ("M=5", u5)):
        e = from_images(variance_ratio, ad, u)
        if e is not None:
            subs.append((f"indirect variance adaptive / uniform {name}: {ratio_text(e)}", verdict(e.z)))
        missing |= e is None
    hp = from_images(hp_predicts_variance, u4)
    subs += [hp] if hp else []
    t = paired_difference(ad.metric("time_s"), u5.metric("time_s"))
    lines = [s for s, _ in subs] + [f"time uniform M=5 - adaptive: {t.text('.2f')} s (equal time needs workers: 1)"]
    lines += [f"variance ratios or the H_p map: {NEEDS_IMAGES}"] if missing or not hp else []
    return lines, combine([v for _, v in subs])


def fig4(ev):
    ps = sorted(ev.points.values(), key=lambda p: int(p.row["m1"]))
    m1 = np.array([int(p.row["m1"]) for p in ps], float)
    times = np.stack([[p.metric("time_s")[s] for p in ps] for s in sorted(ps[0].rows)])  # [S, K]
    slope = jackknife(lambda t: float(np.polyfit(m1, t.mean(axis=0), 1)[0]), times)
    lines = [f"time slope over M_1: {slope.text('.3g')} s per unit M_1"]
    verdicts = [verdict(slope.z)]
    base = ps[0]
    rel = []
    for p in ps[1:]:
        d = paired_difference(mse(base), mse(p))
        rel.append(abs(d.value) / np.mean(list(mse(base).values())) + 2 * d.se / np.mean(list(mse(base).values())))
        lines.append(f"M_1 = {p.row['m1']} vs 1: MSE difference {d.text()}")
    small = max(rel) <= 0.10
    lines.append(f"largest |MSE difference| + 2 se relative to M_1 = 1: {max(rel):.1%} (claim: within 10%)")
    verdicts.append("held" if small else "not resolved")
    return lines, combine(verdicts)


#: the paper's Fig. 5 order after covariance: geometric < contrast < entropy < SURE (= uniform)
FIG5_ORDER = ("geometric", "contrast", "entropy", "sure")


def fig5(ev):
    """Covariance lowest, then the paper's order of the baselines: each step of it paired over seeds, at each of
    the paper's two baseline settings (text: M_1 = 16; caption: M_1 = 1, pooled); SURE against uniform reported."""
    cov = ev.find(method="adaptive", sampler="covariance")
    uniform = ev.find(method="ilfr")
    by_m1 = {m1: {} for m1 in (16, 1)}  # {M_1: {sampler: point}}
    for m1, pts in by_m1.items():
        for s in FIG5_ORDER:
            try:
                pts[s] = ev.find(method="adaptive", sampler=s, m1=m1)
            except KeyError:
                pass
    others = {"uniform": uniform, **{f"{s} (M_1 = {m1})": p for m1, pts in by_m1.items() for s, p in pts.items()}}
    subs = [lower(cov, p, f"covariance vs {name}") for name, p in others.items()]
    steps = [lower(pts[a], pts[b], f"{a} vs {b} (M_1 = {m1})") for m1, pts in by_m1.items()
             for a, b in zip(FIG5_ORDER, FIG5_ORDER[1:]) if a in pts and b in pts]
    order = sorted({"covariance": cov, **others}.items(), key=lambda kv: np.mean(list(mse(kv[1]).values())))
    lines = [s for s, _ in subs] + [f"the paper's order: {s}" for s, _ in steps]
    lines += [f"SURE = uniform (the paper): {lower(pts['sure'], uniform, f'sure (M_1 = {m1}) vs uniform')[0]}"
              for m1, pts in by_m1.items() if "sure" in pts]
    lines.append("order by mean MSE: " + " < ".join(k for k, _ in order))
    return lines, combine([v for _, v in subs + steps])


def fig6(ev):
    plain = ev.find(method="ilfr", recursive_passes=0)
    rf = ev.find(method="ilfr", recursive_passes=1)
    ad = ev.find(method="adaptive", recursive_passes=0)
    adrf = ev.find(method="adaptive", recursive_passes=1)
    subs = [lower(ad, p, f"adaptive vs {n}") for n, p in (("plain", plain), ("recursive", rf), ("adaptive + recursive", adrf))]
    ref = ev.reference()
    if not all(p.has_images() for p in (plain, rf)):
        subs.append((f"bias^2 and variance: {NEEDS_IMAGES}", None))
    elif ref is not None and "indirect" in ref:
        rvar = ref.get("indirect_variance")
        seeds = sorted(set(plain.rows) & set(rf.rows))
        both = np.stack([plain.images("indirect", seeds), rf.images("indirect", seeds)], axis=1)
        e = jackknife(lambda x: bias_variance(x[:, 1], ref["indirect"], rvar)[0] - bias_variance(x[:, 0], ref["indirect"], rvar)[0], both)
        bp, vp = bias_variance(both[:, 0], ref["indirect"], rvar)
        br, vr = bias_variance(both[:, 1], ref["indirect"], rvar)
        subs.append((f"bias^2 plain {bp:.3g}, recursive {br:.3g} (difference {e.text()}); variance plain {vp:.3g}, "
                     f"recursive {vr:.3g}", verdict(e.z)))
        ve = variance_ratio(rf, plain)
        subs.append((f"variance recursive / plain: {ratio_text(ve)}", verdict(ve.z)))
    else:
        subs.append(("bias^2: the reference EXR is not here (run the experiment here)", None))
    return [s for s, _ in subs], combine([v for _, v in subs if v])


def window_mse(p: PointEvidence, reference: np.ndarray, radius: int) -> dict[int, float]:
    """{seed: MSE of the (2R+1)^2 window means of the indirect layer} against the reference's window means.

    What AAF's random picks can lower: a pixel reads each tap's cached samples
    once, so its own variance does not depend on the allocation, only the
    correlation within a window does (README, Method M8).
    """
    import torch

    def means(a):
        t = torch.from_numpy(np.ascontiguousarray(a, np.float64)).permute(2, 0, 1)[None]
        return torch.nn.functional.avg_pool2d(t, 2 * radius + 1, 1, radius, count_include_pad=False)[0].numpy()

    ref = means(reference)
    imgs = p.images("indirect")
    return {s: float(np.mean((means(imgs[i]) - ref) ** 2)) for i, s in enumerate(sorted(p.rows))}


def fig7(ev):
    """AAF: covariance-guided (M_1 = 1, Mbar_2 = 0.5) against uniform M_p = 1, 1.5 (equal samples), 2.8 (equal time)."""
    ad = ev.find(method="aaf_adaptive", sampler="covariance")
    uni = {mp: p for mp in ("1", "1.5", "2.8") for p in ev.points.values()
           if p.row["method"] == "aaf" and p.row.get("mp") not in (None, "") and float(p.row["mp"]) == float(mp)}
    subs = [lower(ad, u, f"covariance-guided vs uniform M_p = {mp}") for mp, u in uni.items()]
    ref = ev.reference()
    if not ad.has_images():
        subs.append((f"window-mean error: {NEEDS_IMAGES}", None))
    elif ref is not None and "indirect" in ref and ad.row.get("radius"):
        r = int(float(ad.row["radius"]))
        wa = window_mse(ad, ref["indirect"], r)
        for mp in ("1.5", "2.8"):
            if mp in uni:
                d = paired_difference(wa, window_mse(uni[mp], ref["indirect"], r))
                subs.append((f"window-mean MSE (R = {r}) vs uniform M_p = {mp}: {d.text()}", verdict(d.z)))
    t = paired_difference(ad.metric("time_s"), uni["2.8"].metric("time_s")) if "2.8" in uni else None
    lines = [s for s, _ in subs] + ([f"time uniform M_p = 2.8 - adaptive: {t.text('.2f')} s"] if t else [])
    return lines, combine([v for _, v in subs if v])


def find_float(ev: ExperimentEvidence, key: str, value: float, **want) -> PointEvidence:
    """The one point matching ``want`` whose ``key`` column equals ``value`` as a number ("1" = "1.0")."""
    hits = [p for p in ev.points.values() if all(str(p.row.get(k, "")) == str(v) for k, v in want.items())
            and p.row.get(key) not in (None, "") and float(p.row[key]) == float(value)]
    if len(hits) != 1:
        raise KeyError(f"{len(hits)} points of {ev.exp_dir.name} match {want}, {key} = {value}")
    return hits[0]


def lower_on(a: PointEvidence, b: PointEvidence, metric: str, what: str) -> tuple[str, str]:
    """Sub-claim "a has lower ``metric`` than b", paired over seeds (from results.csv)."""
    d = paired_difference(a.metric(metric), b.metric(metric))
    return f"{what}: {metric}(b) - {metric}(a) = {d.text()}", verdict(d.z)


def fig8(ev):
    """Adaptive ILFR (M = 4) against photon mapping (1, 2 photons per pixel; 512 gather rays), contact mask and all."""
    ilfr = ev.find(method="adaptive", sampler="covariance")
    subs = []
    for metric in ("rmse_indirect_contact", "rmse_indirect"):
        for ppp in (1, 2):
            pm = find_float(ev, "ppp", ppp, method="photon", gather_sampler="uniform")
            subs.append(lower_on(ilfr, pm, metric, f"adaptive ILFR vs photon ppp = {ppp}"))
    lines = [s for s, _ in subs]
    try:  # ours: the covariance heuristic allocating gather rays (reported, not part of the paper's claim)
        uni = find_float(ev, "ppp", 2, method="photon", gather_sampler="uniform")
        cov = find_float(ev, "ppp", 2, method="photon", gather_sampler="covariance")
        lines.append("ours (not the paper's): " + lower_on(cov, uni, "rmse_indirect_contact",
                                                          "H_p-allocated vs uniform gather rays, ppp = 2")[0])
    except KeyError:
        pass
    return lines, combine([v for _, v in subs[:2]])  # the claim is about the contact mask


CLAIMS = {
    "fig2_variance_split": ("Fig. 2: Var(a) ~ Var(b) + Var(c); (b) variance-term, (c) covariance-term dominated", fig2),
    "fig3_uniform_vs_adaptive": ("Fig. 3: adaptive below uniform at equal samples (M = 4) and equal time (M = 5)", fig3),
    "fig3_paper_regime": ("Fig. 3 at the paper's rays per disk per pixel (N = 32 at 128x128)", fig3),
    "fig4_m1_sweep": ("Fig. 4: time grows with M_1; error differs little", fig4),
    "fig5_samplers": ("Fig. 5: covariance sampler lowest error at equal budget", fig5),
    "fig5_paper_regime": ("Fig. 5 at the paper's rays per disk per pixel (N = 32 at 128x128)", fig5),
    "fig6_recursive": ("Fig. 6: adaptive alone lowest error; recursive filtering smooths but adds bias", fig6),
    "fig7_aaf": ("Fig. 7: covariance-guided AAF below uniform AAF (M_p = 1, 1.5, 2.8)", fig7),
    "fig8_photon": ("Fig. 8: adaptive ILFR (M = 4) below photon mapping + final gathering (1, 2 photons per pixel) "
                    "at contacts and corners", fig8),
}


def check(name: str, exp_dir: Path) -> tuple[list[str], str]:
    """(measured lines, verdict) of one experiment; a missing image or point is 'cannot evaluate'."""
    try:
        return CLAIMS[name][1](load_experiment(exp_dir))
    except (KeyError, ValueError, FileNotFoundError) as e:
        return [f"cannot evaluate: {e}"], "-"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", default="results")
    ap.add_argument("--suffix", default="_quick")
    ap.add_argument("--out", default=None)
    ap.add_argument("--only", nargs="*", default=None, help="experiment names to check (default: all)")
    args = ap.parse_args()
    lines = ["| experiment | claim | paper | measured (paired over seeds: estimate ± se, z) | verdict |",
             "|---|---|---|---|---|"]
    missing = []
    for name, (claim, _) in CLAIMS.items():
        if args.only is not None and name not in args.only:
            continue
        exp_dir = Path(args.root) / f"{name}{args.suffix}"
        runs = list((exp_dir / "runs").glob("*.exr")) if (exp_dir / "runs").is_dir() else []
        if not (exp_dir / "results.csv").exists():
            quick = " --quick" if args.suffix == "_quick" else ""
            missing.append(f"reuse-torch run configs/{name}.yaml{quick} --out {args.root}")
            lines.append(f"| {name}{args.suffix} | {claim} | {PAPER.get(name, '')} | not run here | - |")
            continue
        measured, outcome = check(name, exp_dir)
        if not runs and name in IMAGE_CLAIMS:
            quick = " --quick" if args.suffix == "_quick" else ""
            missing.append(f"reuse-torch run configs/{name}.yaml{quick} --out {args.root}")
        lines.append(f"| {name}{args.suffix} | {claim} | {PAPER.get(name, '')} | {'<br>'.join(measured)} | {outcome} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        atomic_write_text(args.out, text)
    if missing:
        print("check_claims: these experiments have no per-seed images here (runs/*.exr are not committed); "
              "run them first:\n  " + "\n  ".join(missing), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
