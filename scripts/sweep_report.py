"""The tables and plots of scripts/sweep.py, one kind per experiment file's ``report``.

Each writes into the experiment's folder: table.md (the table with the paper's figures beside
ours, the notes on where the paper is silent or differs, and the command), table.csv (the same
numbers, unrounded) and a plot drawn like the paper's (PNG, its data as CSV).  Measures:
scripts/sweep_measures.py.  Every row says how many environments it averages.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from scripts.sweep_measures import (BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, final_max, max_curve, mean_interval, paired_ratio, ratio_of_averages_curve,
                                    time_avg_max)

NAMES = {"clairvoyant": "Clairvoyant", "ccvt": "Centralized CVT", "dcvt": "Decentralized CVT", "sfcc": "SFCC",
         "lpac": "LPAC", "lpac_delayed": "LPAC (delayed GNN)", "lpac_staged": "LPAC (robot by robot)",
         "lpac_delayed_staged": "LPAC (delayed GNN, robot by robot)"}
# The paper's colours (its mSteelGray, mDarkRed, mGreen, mDarkBlue); D-CVT is not in its figure.
COLORS = {"clairvoyant": "#5f7a8c", "sfcc": "#8b1c1c", "ccvt": "#2e8b3a", "lpac": "#1c3f8b", "dcvt": "#d07a1a",
          "lpac_delayed": "#7a4fb0"}
FIELD_COLORS = ["#2e8b3a", "#1f4fd8", "#d02020", "#5f7a8c", "#d07a1a", "#7a4fb0", "#8b5a2b", "#c03c8c",
                "#3c8c8c", "#808000"]
FIELD_STYLES = [":", (0, (5, 5)), "-", (0, (3, 5, 1, 5))]     # the paper's dotted / loosely dashed / solid / dash-dot


# -- small helpers ---------------------------------------------------------------------------------
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _seeds(per: dict, controllers) -> list:
    """Seeds every one of the controllers has a result for (paired measures use only those)."""
    sets = [set(per.get(c, {})) for c in controllers]
    return sorted(set.intersection(*sets)) if sets else []


def _finals(per, c, seeds):
    return np.array([final_max(per[c][s]["costs"]) for s in seeds])


def _tavgs(per, c, seeds):
    return np.array([time_avg_max(per[c][s]["costs"]) for s in seeds])


def _curves(per, c, seeds):
    return np.stack([max_curve(per[c][s]["costs"]) for s in seeds])


def _dt_s(exp) -> float:
    return exp.settings[0].cfg.dynamics.dt_s


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return f"{v:.3f}"
    return str(v)


def write_table(rows: list[dict], folder: Path, title: str, intro: list[str], notes: list[str], command: str,
                extra: list[str] = ()) -> str:
    """table.csv (raw values) and table.md: 'x', 'x_lo', 'x_hi' become one column 'x [95% CI]'."""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(folder / "table.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys)
        for r in rows:
            w.writerow(["" if r.get(k) is None else (f"{r[k]:.6g}" if isinstance(r.get(k), float) else r.get(k))
                        for k in keys])
    cols = [k for k in keys if not (k.endswith("_lo") or k.endswith("_hi"))]

    def cell(r, k):
        if f"{k}_lo" in keys and r.get(k) is not None and r.get(f"{k}_lo") is not None:
            return f"{_fmt(r[k])} [{_fmt(r[f'{k}_lo'])}, {_fmt(r[f'{k}_hi'])}]"
        return _fmt(r.get(k))
    head = [f"{k} [95% CI]" if f"{k}_lo" in keys else k for k in cols]
    lines = [f"# {title}", "", *intro, "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cell(r, k) for k in cols) + " |" for r in rows]
    lines += ["", *extra]
    if notes:
        lines += ["", "Notes:", ""] + [f"- {n}" for n in notes]
    lines += ["", f"Made by: `{command}`", ""]
    text = "\n".join(lines)
    (folder / "table.md").write_text(text)
    return text


def _ratio_fields(per, a="lpac", b="ccvt") -> dict:
    """LPAC against C-CVT on one setting: both measures, final and time-averaged, and best counts."""
    seeds = _seeds(per, [a, b])
    if not seeds:
        return {"envs": 0}
    fa, fb = _finals(per, a, seeds), _finals(per, b, seeds)
    ta, tb = _tavgs(per, a, seeds), _tavgs(per, b, seeds)
    pf, pt = paired_ratio(fa, fb), paired_ratio(ta, tb)
    return {"envs": len(seeds), f"{b}_best": pf["b_better"], f"{a}_best": pf["a_better"],
            f"{b}_final_max": float(fb.mean()), f"{a}_final_max": float(fa.mean()),
            "ratio_final": pf["ratio_of_averages"], "ratio_final_lo": pf["ratio_of_averages_lo"],
            "ratio_final_hi": pf["ratio_of_averages_hi"],
            "mean_ratio_final": pf["mean_of_ratios"], "mean_ratio_final_lo": pf["mean_of_ratios_lo"],
            "mean_ratio_final_hi": pf["mean_of_ratios_hi"],
            "ratio_time_avg": pt["ratio_of_averages"], "ratio_time_avg_lo": pt["ratio_of_averages_lo"],
            "ratio_time_avg_hi": pt["ratio_of_averages_hi"]}


RATIO_INTRO = [
    "LPAC / C-CVT of the max normalised cost: `ratio_final` is the ratio of averages (mean LPAC / mean "
    "C-CVT, what the paper's table gives), `mean_ratio_final` the mean of per-environment ratios (what "
    "scripts/evaluate.py prints), both at the final step; `ratio_time_avg` the ratio of averages of the "
    "time-averaged max cost (steps 1..S). Intervals: 95% percentile bootstrap over environments (pairs "
    "resampled together). `*_best`: environments where that controller ends lower. `envs`: environments "
    "averaged (both controllers present)."]


def _ratio_curves(exp, res, a="lpac", b="ccvt"):
    curves = {}
    for s in exp.settings:
        per = res[s.name]
        seeds = _seeds(per, [a, b])
        if seeds:
            curves[s.name] = ratio_of_averages_curve(_curves(per, a, seeds), _curves(per, b, seeds))
    return curves


def _write_curves_csv(path: Path, dt_s: float, columns: dict) -> None:
    if not columns:
        path.write_text("time_s\n")
        return
    n = max(len(v) for v in columns.values())
    t = np.arange(n) * dt_s
    data = [t] + [np.pad(np.asarray(v, float), (0, n - len(v)), constant_values=np.nan) for v in columns.values()]
    np.savetxt(path, np.column_stack(data), delimiter=",", header=",".join(["time_s", *columns]), comments="",
               fmt="%.6g")


# -- experiment 1: cost curves over time ---------------------------------------------------------------
def report_curves(exp, res, folder: Path, command: str):
    setting = exp.settings[0]
    per = res[setting.name]
    ctrls = exp.controllers
    paper = exp.paper.get("ratio_to_clairvoyant", {})
    common = _seeds(per, ctrls)
    rivals = [c for c in ctrls if c != "clairvoyant"]
    best = {}
    if common and rivals:
        finals = np.stack([_finals(per, c, common) for c in rivals])
        winner = np.argmin(finals, axis=0)
        best = {c: int((winner == i).sum()) for i, c in enumerate(rivals)}
    rows = []
    for c in ctrls:
        seeds = sorted(per[c])
        row = {"controller": c, "envs": len(seeds)}
        if seeds:
            f = _finals(per, c, seeds)
            row |= {"final_max_mean": float(f.mean()), "final_max_std": float(f.std()),
                    "time_avg_max_mean": float(_tavgs(per, c, seeds).mean())}
        pair = _seeds(per, [c, "clairvoyant"]) if "clairvoyant" in ctrls else []
        if pair:
            pr = paired_ratio(_finals(per, c, pair), _finals(per, "clairvoyant", pair))
            row |= {"clairvoyant_envs": len(pair),
                    "ratio_to_clairvoyant": pr["ratio_of_averages"], "ratio_to_clairvoyant_lo": pr["ratio_of_averages_lo"],
                    "ratio_to_clairvoyant_hi": pr["ratio_of_averages_hi"],
                    "mean_ratio_to_clairvoyant": pr["mean_of_ratios"],
                    "mean_ratio_to_clairvoyant_lo": pr["mean_of_ratios_lo"],
                    "mean_ratio_to_clairvoyant_hi": pr["mean_of_ratios_hi"]}
        row |= {f"best_of_{len(rivals)}_rivals": best.get(c) if c in rivals else None,
                "paper_ratio_to_clairvoyant": paper.get(c, 1.0 if c == "clairvoyant" else None)}
        rows.append(row)
    extra = []
    if "lpac" in ctrls and "ccvt" in ctrls:
        r = _ratio_fields(per)
        if r["envs"]:
            extra.append(f"LPAC / C-CVT over {r['envs']} environments: ratio of averages {r['ratio_final']:.3f} "
                         f"[{r['ratio_final_lo']:.3f}, {r['ratio_final_hi']:.3f}], mean of per-environment ratios "
                         f"{r['mean_ratio_final']:.3f} [{r['mean_ratio_final_lo']:.3f}, {r['mean_ratio_final_hi']:.3f}] "
                         f"(final step); time-averaged {r['ratio_time_avg']:.3f}; LPAC ends lower in "
                         f"{r['lpac_best']} of {r['envs']}. Paper: {paper.get('lpac', 0) / paper.get('ccvt', 1):.2f} "
                         f"(1.81 / 3.46 from its caption).")
    by = {r["controller"]: r for r in rows}
    for c in ("ccvt", "dcvt", "sfcc", "lpac"):
        ours, theirs = by.get(c, {}).get("ratio_to_clairvoyant"), paper.get(c)
        if ours is not None and theirs is not None:
            side = "closer to" if ours < theirs else "farther from"
            extra.append(f"{NAMES[c]}: +{100 * (ours - 1):.0f}% over the clairvoyant here (ratio of averages) against "
                         f"+{100 * (theirs - 1):.0f}% in the paper: ours sits {side} the clairvoyant.")
    intro = [f"{setting.row.get('label', setting.name)}; final step {setting.cfg.episode.num_steps}. Max normalised "
             "cost J_m / J_ref (ours; the paper's normalisation is not stated). `ratio_to_clairvoyant`: ratio of "
             "averages; `mean_ratio_to_clairvoyant`: mean of per-environment ratios; 95% bootstrap intervals."]
    text = write_table(rows, folder, f"Experiment {exp.number}: {exp.title}", intro, exp.paper.get("notes", []),
                       command, extra)
    # plot: mean and std band of the max cost, as the paper's figure (thick mean, thin dashed std lines)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    cols = {}
    for c in ctrls:
        seeds = sorted(per[c])
        if not seeds:
            continue
        cv = _curves(per, c, seeds)
        mean, std = cv.mean(0), cv.std(0)
        t = np.arange(len(mean)) * _dt_s(exp)
        col = COLORS.get(c)
        ax.plot(t, mean, color=col, lw=2, label=f"{NAMES.get(c, c)} ({len(seeds)} envs)")
        ax.plot(t, mean + std, color=col, lw=0.7, ls="--")
        ax.plot(t, mean - std, color=col, lw=0.7, ls="--")
        ax.fill_between(t, mean - std, mean + std, color=col, alpha=0.15)
        cols[c], cols[f"{c}_std"] = mean, std
    ax.set_xlabel("Time [s]")
    ax.set_ylabel("Normalized Coverage Cost (max over IDFs)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=3, loc="upper center", bbox_to_anchor=(0.5, 1.15))
    fig.tight_layout()
    fig.savefig(folder / "cost_curves.png", dpi=130)
    plt.close(fig)
    _write_curves_csv(folder / "cost_curves.csv", _dt_s(exp), cols)
    return text


# -- experiment 2: the robots / IDFs table ---------------------------------------------------------------
def report_table(exp, res, folder: Path, command: str):
    rows = []
    for s in exp.settings:
        p = s.row.get("paper", {})
        r = {"group": s.row.get("group", ""), "value": s.row.get("value", s.name), "setting": s.name}
        r |= _ratio_fields(res[s.name])
        r |= {"paper_ccvt_best": p.get("ccvt_best"), "paper_lpac_best": p.get("lpac_best"),
              "paper_ccvt_avg_max": p.get("ccvt_avg_max"), "paper_lpac_avg_max": p.get("lpac_avg_max"),
              "paper_ratio": (p["lpac_avg_max"] / p["ccvt_avg_max"]) if p.get("ccvt_avg_max") else None}
        rows.append(r)
    extra = [_gap_line(rows)]
    text = write_table(rows, folder, f"Experiment {exp.number}: {exp.title}", RATIO_INTRO
                       + ["The paper's `# Best Environments` are of 100 environments; ours of `envs`."],
                       exp.paper.get("notes", []), command, extra)
    curves = _ratio_curves(exp, res)
    groups = list(dict.fromkeys(s.row.get("group", "") for s in exp.settings))
    plt = _plt()
    fig, axes = plt.subplots(1, len(groups), figsize=(5.2 * len(groups), 3.8), squeeze=False)
    cols = {}
    for ax, g in zip(axes[0], groups):
        entries = [s for s in exp.settings if s.row.get("group", "") == g and s.name in curves]
        values = [s.row.get("value", i) for i, s in enumerate(entries)]
        _colormap_lines(plt, ax, [curves[s.name] for s in entries], values, _dt_s(exp), f"# {g}")
        for s, v in zip(entries, values):
            cols[f"{g}_{v}"] = curves[s.name]
        ax.set_title(f"Varying number of {g}", fontsize=10)
    fig.tight_layout()
    fig.savefig(folder / "ratio_curves.png", dpi=130)
    plt.close(fig)
    _write_curves_csv(folder / "ratio_curves.csv", _dt_s(exp), cols)
    return text


def _gap_line(rows) -> str:
    gaps = [(r["value"], r["ratio_final"], r["paper_ratio"]) for r in rows
            if r.get("ratio_final") is not None and r.get("paper_ratio") is not None]
    if not gaps:
        return "No results yet."
    worse = [f"{v}: {o:.3f} vs {p:.3f}" for v, o, p in gaps if o > p]
    return ("Ours (ratio of averages, final step) against the paper's ratio: " +
            (f"higher (LPAC's edge smaller) at {'; '.join(worse)}." if worse else "at or below the paper's at every row."))


def _colormap_lines(plt, ax, curves, values, dt_s, label, ticklabels=None):
    """One ratio curve per value, coloured along the paper's red-blue map, with a colour bar."""
    import matplotlib as mpl
    if not curves:
        ax.text(0.5, 0.5, "no results yet", ha="center", transform=ax.transAxes)
        return
    lo, hi = min(values), max(values)
    norm = mpl.colors.Normalize(vmin=lo, vmax=hi if hi > lo else lo + 1)
    # pgfplots' "redblue": red to blue, no white middle (every line stays visible)
    cmap = mpl.colors.LinearSegmentedColormap.from_list("redblue", ["#cc0000", "#0000cc"])
    for cv, v in zip(curves, values):
        ax.plot(np.arange(len(cv)) * dt_s, cv, color=cmap(norm(v)), lw=1.4)
    sm = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
    bar = plt.colorbar(sm, ax=ax, ticks=values, pad=0.02)
    if ticklabels:
        bar.ax.set_yticklabels(ticklabels, fontsize=7)
    bar.set_label(label, fontsize=8)
    ax.axhline(1.0, color="k", lw=0.6, alpha=0.5)
    ax.set_xlabel("Time [s]")
    ax.set_ylabel("LPAC / C-CVT (ratio of averages)")
    ax.grid(True, which="both", alpha=0.3)


# -- experiment 3: communication radius x sensor size --------------------------------------------------
def report_grid(exp, res, folder: Path, command: str):
    claim = exp.paper.get("claim_max_ratio")
    rows = []
    for s in exp.settings:
        r = {"comm_radius_m": s.row.get("rc"), "sensor_px": s.row.get("sensor")} | _ratio_fields(res[s.name])
        r |= {"paper": f"< {claim:g} (figure, no value)" if claim else "",
              "ours_below_claim": (r["ratio_final"] < claim) if claim and "ratio_final" in r else None}
        rows.append(r)
    text = write_table(rows, folder, f"Experiment {exp.number}: {exp.title}", RATIO_INTRO,
                       exp.paper.get("notes", []), command)
    curves = _ratio_curves(exp, res)
    sensor_colors = {64: "#d02020", 96: "#1f4fd8", 128: "#2e8b3a"}
    rc_styles = {192: "-", 256: (0, (5, 5)), 320: (0, (1, 4))}
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    cols = {}
    for s in exp.settings:
        if s.name not in curves:
            continue
        rc, sr = s.row.get("rc"), s.row.get("sensor")
        cv = curves[s.name]
        ax.plot(np.arange(len(cv)) * _dt_s(exp), cv, color=sensor_colors.get(sr), ls=rc_styles.get(rc, "-"), lw=1.6,
                label=f"({rc}, {sr})")
        cols[f"{rc}_{sr}"] = cv
    ax.axhline(1.0, color="k", lw=0.6, alpha=0.5)
    ax.set_xlabel("Time [s]")
    ax.set_ylabel("Coverage cost ratio (LPAC / Centralized CVT)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(ncol=3, fontsize=8, title="(comm radius m, sensor px)", title_fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "ratio_curves.png", dpi=130)
    plt.close(fig)
    _write_curves_csv(folder / "ratio_curves.csv", _dt_s(exp), cols)
    return text


# -- experiment 4: environment size -------------------------------------------------------------------
def report_scaling(exp, res, folder: Path, command: str):
    claim = exp.paper.get("claim_max_ratio")
    rows = []
    for s in exp.settings:
        r = {"size_m": s.row.get("size_m"), "robots": s.row.get("robots")} | _ratio_fields(res[s.name])
        r |= {"paper": f"<= {claim:g} (text: at least 35% better)" if claim else "",
              "ours_meets_claim": (r["ratio_final"] <= claim) if claim and "ratio_final" in r else None}
        rows.append(r)
    text = write_table(rows, folder, f"Experiment {exp.number}: {exp.title}", RATIO_INTRO,
                       exp.paper.get("notes", []), command)
    curves = _ratio_curves(exp, res)
    entries = [s for s in exp.settings if s.name in curves]
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.2, 4.2))
    _colormap_lines(plt, ax, [curves[s.name] for s in entries], [s.row.get("size_m") for s in entries], _dt_s(exp),
                    "side m (robots)", [f"{s.row.get('size_m')} ({s.row.get('robots')})" for s in entries])
    ax.set_title("Varying environment length and robots", fontsize=10)
    fig.tight_layout()
    fig.savefig(folder / "ratio_curves.png", dpi=130)
    plt.close(fig)
    _write_curves_csv(folder / "ratio_curves.csv", _dt_s(exp),
                      {f"{s.row.get('size_m')}_{s.row.get('robots')}": curves[s.name] for s in entries})
    return text


# -- experiment 5: constrained coverage -----------------------------------------------------------------
def _infeasible(per, c, seeds) -> np.ndarray:
    """(envs, M) bool: J_m / J_ref > alpha_m at the final step."""
    return np.stack([per[c][s]["costs"][-1] > per[c][s]["thresholds"] for s in seeds]) if seeds else np.zeros((0, 0))


def report_constrained(exp, res, folder: Path, command: str):
    ctrls = exp.controllers
    except_mu = exp.paper.get("lpac_fields_under_half_of_ccvt_except", [])
    rows, problems = [], {c: [] for c in ctrls}
    for s in exp.settings:
        per = res[s.name]
        mu = s.row.get("mu", s.cfg.dual.constraint_mu)
        r = {"mu": mu}
        for c in ctrls:
            seeds = sorted(per[c])
            inf = _infeasible(per, c, seeds)
            r |= {f"{c}_envs": len(seeds),
                  f"{c}_infeasible_fields_pct": 100 * float(inf.mean()) if len(seeds) else None,
                  f"{c}_infeasible_problems_pct": 100 * float(inf.any(axis=1).mean()) if len(seeds) else None}
        if "lpac" in ctrls and "ccvt" in ctrls and r.get("lpac_infeasible_fields_pct") is not None \
                and r.get("ccvt_infeasible_fields_pct") is not None:
            r["lpac_fields_under_half_ccvt"] = r["lpac_infeasible_fields_pct"] < 0.5 * r["ccvt_infeasible_fields_pct"]
            paired = _seeds(per, ["lpac", "ccvt"])
            problems["lpac"].append(_infeasible(per, "lpac", paired).any(axis=1))
            problems["ccvt"].append(_infeasible(per, "ccvt", paired).any(axis=1))
        r["paper_lpac_fields_under_half_ccvt"] = (f"no ({exp.paper.get('lpac_fields_at_0_3_pct')}%)"
                                                  if any(abs(mu - m) < 1e-9 for m in except_mu) else "yes")
        rows.append(r)
    extra = []
    if problems["lpac"]:
        lp = np.array([p.mean() for p in problems["lpac"]]) * 100
        cc = np.array([p.mean() for p in problems["ccvt"]]) * 100
        # bootstrap: environments resampled within each mu (pairs together), then the mean over mu
        rng = np.random.default_rng(BOOTSTRAP_SEED)
        diff = [a.astype(float) - b.astype(float) for a, b in zip(problems["lpac"], problems["ccvt"])]
        draws = np.mean([d[rng.integers(0, len(d), size=(BOOTSTRAP_RESAMPLES, len(d)))].mean(1) for d in diff], axis=0)
        lo, hi = np.percentile(100 * draws, [2.5, 97.5])
        extra.append(f"Averaged over the {len(lp)} levels of mu: LPAC infeasible in {lp.mean():.1f}% of problems, "
                     f"C-CVT in {cc.mean():.1f}%: {cc.mean() - lp.mean():.1f} points fewer for LPAC (95% bootstrap "
                     f"interval of LPAC - C-CVT: [{lo:.1f}, {hi:.1f}] points; relative: "
                     f"{100 * (1 - lp.mean() / cc.mean()) if cc.mean() else float('nan'):.0f}% fewer). "
                     f"Paper: 'LPAC is infeasible for {exp.paper.get('lpac_fewer_infeasible_problems')}% less problems'.")
    intro = ["Share of infeasible IDFs (J_m / J_ref > alpha_m at the final step) and of infeasible problems (any "
             "IDF), per mu and controller; `<c>_envs` environments each. `lpac_fields_under_half_ccvt`: the "
             "paper's claim, row by row."]
    text = write_table(rows, folder, f"Experiment {exp.number}: {exp.title}", intro, exp.paper.get("notes", []),
                       command, extra)
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    styles = {"ccvt": ("--", "#e07b00", "#8b1c1c"), "lpac": ("-", "#1f4fd8", "#2e8b3a"),
              "clairvoyant": (":", "#5f7a8c", "#3a4a55")}
    for c in ctrls:
        ls, cf, cp = styles.get(c, ("-.", None, None))
        mus = [r["mu"] for r in rows if r.get(f"{c}_infeasible_fields_pct") is not None]
        if not mus:
            continue
        ax.plot(mus, [r[f"{c}_infeasible_fields_pct"] for r in rows if r.get(f"{c}_infeasible_fields_pct") is not None],
                marker="o", ls=ls, color=cf, lw=1.8, label=f"{NAMES.get(c, c)} (constraints)")
        ax.plot(mus, [r[f"{c}_infeasible_problems_pct"] for r in rows if r.get(f"{c}_infeasible_fields_pct") is not None],
                marker="s", ls=ls, color=cp, lw=1.8, label=f"{NAMES.get(c, c)} (problems)")
    ax.set_xlabel("Constraint Levels (mu)")
    ax.set_ylabel("Infeasibility (%)")
    ax.set_ylim(-2, 102)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "infeasibility.png", dpi=130)
    plt.close(fig)
    with open(folder / "infeasibility.csv", "w", newline="") as f:
        w = csv.writer(f)
        keys = ["mu"] + [f"{c}_{k}" for c in ctrls for k in ("infeasible_fields_pct", "infeasible_problems_pct")]
        w.writerow(keys)
        for r in rows:
            w.writerow([_fmt(r.get(k)) for k in keys])
    return text


# -- experiment 6: the per-IDF case study ----------------------------------------------------------------
def _switches(lam: np.ndarray, dt_s: float) -> list[float]:
    arg = np.argmax(lam, axis=1)
    return [float(t * dt_s) for t in np.flatnonzero(arg[1:] != arg[:-1]) + 1]


def report_case_study(exp, res, folder: Path, command: str):
    setting = exp.settings[0]
    per = res[setting.name]
    seed = exp.seeds[0]
    dt = _dt_s(exp)
    rows = []
    for c in exp.controllers:
        run = per[c].get(seed)
        r = {"controller": c, "seed": seed, "envs": int(run is not None)}
        if run is not None:
            costs, lam = run["costs"], run["lam"]
            sw = _switches(lam, dt)
            r |= {f"final_cost_{m}": float(costs[-1, m]) for m in range(costs.shape[1])}
            r |= {"final_max": final_max(costs), "time_avg_max": time_avg_max(costs)}
            r |= {f"final_lambda_{m}": float(lam[-1, m]) for m in range(lam.shape[1])}
            r |= {"largest_lambda_start": int(np.argmax(lam[1])) if len(lam) > 1 else int(np.argmax(lam[0])),
                  "largest_lambda_end": int(np.argmax(lam[-1])), "lambda_switches": len(sw),
                  "last_switch_s": sw[-1] if sw else None}
        rows.append(r)
    intro = [f"One environment (seed {seed}), {setting.row.get('label', setting.name)}: per-IDF cost J_m / J_ref and "
             "lambda_m at the final step; `largest_lambda_*`: index of the largest dual variable just after the "
             "first update and at the end; `last_switch_s`: when the largest lambda last changed IDF. Paper: the "
             f"largest lambda switches at around {exp.paper.get('lambda_switch_s')} s for the clairvoyant and LPAC."]
    text = write_table(rows, folder, f"Experiment {exp.number}: {exp.title}", intro, exp.paper.get("notes", []),
                       command)
    plt = _plt()
    n = len(exp.controllers)
    fig, axes = plt.subplots(2, n, figsize=(3.3 * n, 4.6), sharex=True, sharey="row", squeeze=False)
    cols = {}
    for j, c in enumerate(exp.controllers):
        run = per[c].get(seed)
        axes[0, j].set_title(NAMES.get(c, c), fontsize=9)
        if run is None:
            axes[0, j].text(0.5, 0.5, "no result yet", ha="center", transform=axes[0, j].transAxes)
            continue
        t = np.arange(len(run["costs"])) * dt
        for m in range(run["costs"].shape[1]):
            style = dict(color=FIELD_COLORS[m % len(FIELD_COLORS)], ls=FIELD_STYLES[m % len(FIELD_STYLES)], lw=1.4)
            axes[0, j].plot(t, run["costs"][:, m], **style, label=f"IDF {m}")
            axes[1, j].plot(t, run["lam"][:, m], **style)
            cols[f"{c}_obj_{m}"], cols[f"{c}_lambda_{m}"] = run["costs"][:, m], run["lam"][:, m]
        for ax in axes[:, j]:
            ax.grid(True, which="both", alpha=0.3)
        axes[1, j].set_xlabel("Time [s]")
    axes[0, 0].set_ylabel("cost J_m / J_ref")
    axes[1, 0].set_ylabel("lambda_m")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / "case_study.png", dpi=130)
    plt.close(fig)
    _write_curves_csv(folder / "case_study.csv", dt, cols)
    return text


# -- experiment 7: position noise -------------------------------------------------------------------------
def report_noise(exp, res, folder: Path, command: str):
    ctrls = exp.controllers
    base = exp.settings[0]
    rows = []
    for s in exp.settings:
        per, sigma = res[s.name], s.row.get("sigma_m", s.cfg.robots.position_noise_std_m)
        for c in ctrls:
            seeds = sorted(per[c])
            r = {"sigma_m": sigma, "controller": c, "envs": len(seeds)}
            if seeds:
                mean, lo, hi = mean_interval(_finals(per, c, seeds))
                r |= {"final_max": mean, "final_max_lo": lo, "final_max_hi": hi,
                      "time_avg_max": float(_tavgs(per, c, seeds).mean())}
            pair = sorted(set(seeds) & set(res[base.name][c]))
            if pair and s is not base:
                pr = paired_ratio(_finals(per, c, pair), _finals(res[base.name], c, pair))
                r |= {"vs_sigma0_envs": len(pair), "ratio_to_sigma0": pr["ratio_of_averages"],
                      "ratio_to_sigma0_lo": pr["ratio_of_averages_lo"], "ratio_to_sigma0_hi": pr["ratio_of_averages_hi"],
                      "mean_ratio_to_sigma0": pr["mean_of_ratios"], "mean_ratio_to_sigma0_lo": pr["mean_of_ratios_lo"],
                      "mean_ratio_to_sigma0_hi": pr["mean_of_ratios_hi"]}
            if c == "lpac" and "ccvt" in ctrls:
                rf = _ratio_fields(per)
                if rf["envs"]:
                    r |= {"lpac_over_ccvt": rf["ratio_final"], "lpac_over_ccvt_lo": rf["ratio_final_lo"],
                          "lpac_over_ccvt_hi": rf["ratio_final_hi"]}
            r["paper"] = "none (beyond the paper)"
            order = ["sigma_m", "controller", "envs", "final_max", "final_max_lo", "final_max_hi", "time_avg_max",
                     "vs_sigma0_envs", "ratio_to_sigma0", "ratio_to_sigma0_lo", "ratio_to_sigma0_hi",
                     "mean_ratio_to_sigma0", "mean_ratio_to_sigma0_lo", "mean_ratio_to_sigma0_hi",
                     "lpac_over_ccvt", "lpac_over_ccvt_lo", "lpac_over_ccvt_hi", "paper"]
            rows.append({k: r.get(k) for k in order})
    intro = ["Final max cost J_m / J_ref (mean over environments, 95% bootstrap interval of the mean) with Gaussian "
             "noise of std sigma per axis on the positions the robots and their maps see; `ratio_to_sigma0`: the "
             "same controller without noise, paired by environment (ratio of averages; `mean_ratio_to_sigma0`: mean "
             "of ratios); `lpac_over_ccvt`: ratio of averages at this sigma."]
    text = write_table(rows, folder, f"Experiment {exp.number}: {exp.title}", intro, exp.paper.get("notes", []),
                       command)
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for c in ctrls:
        rs = [r for r in rows if r["controller"] == c and r.get("final_max") is not None]
        if not rs:
            continue
        x = [r["sigma_m"] for r in rs]
        y = np.array([r["final_max"] for r in rs])
        err = np.array([[r["final_max"] - r["final_max_lo"] for r in rs], [r["final_max_hi"] - r["final_max"] for r in rs]])
        axes[0].errorbar(x, y, yerr=err, marker="o", capsize=3, color=COLORS.get(c), label=NAMES.get(c, c))
        base_sigma = base.row.get("sigma_m", base.cfg.robots.position_noise_std_m)
        rr = [(r["sigma_m"], 1.0 if r["sigma_m"] == base_sigma else r.get("ratio_to_sigma0")) for r in rs]
        rr = [(a, b) for a, b in rr if b is not None]
        axes[1].plot([a for a, _ in rr], [b for _, b in rr], marker="o", color=COLORS.get(c), label=NAMES.get(c, c))
    axes[0].set_ylabel("final max cost (mean, 95% CI)")
    axes[1].set_ylabel("final max cost / same controller at sigma = 0")
    for ax in axes:
        ax.set_xlabel("position noise sigma [m]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / "noise.png", dpi=130)
    plt.close(fig)
    with open(folder / "noise.csv", "w", newline="") as f:
        w = csv.writer(f)
        keys = ["sigma_m", "controller", "envs", "final_max", "final_max_lo", "final_max_hi", "ratio_to_sigma0"]
        w.writerow(keys)
        for r in rows:
            w.writerow([_fmt(r.get(k)) for k in keys])
    return text


REPORTERS = {"curves": report_curves, "table": report_table, "grid": report_grid, "scaling": report_scaling,
             "constrained": report_constrained, "case_study": report_case_study, "noise": report_noise}


def write_report(exp, res: dict, folder: Path, command: str) -> str:
    return REPORTERS[exp.report](exp, res, folder, command)


# -- the report in the docs -----------------------------------------------------------------------
def doc_markers(name: str) -> tuple[str, str]:
    return f"<!-- sweep:{name} -->", f"<!-- /sweep:{name} -->"


def check_docs(doc: Path, names: list[str]) -> None:
    """ValueError unless ``doc`` holds one pair of markers per experiment (checked before any run)."""
    text = doc.read_text()
    for name in names:
        start, end = doc_markers(name)
        if text.count(start) != 1 or text.count(end) != 1 or text.index(start) > text.index(end):
            raise ValueError(f"{doc} needs one '{start}' ... '{end}' block for experiment {name}")


def publish_docs(experiments, out: Path, doc: Path, when: str) -> None:
    """Put each experiment's table.md (less its title) and its plots between the experiment's markers
    in ``doc``; the plots are copied beside it, under img/experiments/."""
    import shutil
    img = doc.parent / "img" / "experiments"
    img.mkdir(parents=True, exist_ok=True)
    text = doc.read_text()
    for exp in experiments:
        folder = out / exp.name
        table = (folder / "table.md").read_text().strip().splitlines()
        body = [line for line in table[1:] if not line.startswith("# ")]
        pictures = []
        for png in sorted(folder.glob("*.png")):
            dest = img / f"{exp.name}_{png.name}"
            shutil.copyfile(png, dest)
            pictures.append(f"![{exp.name}: {png.stem}](img/experiments/{dest.name})")
        start, end = doc_markers(exp.name)
        block = "\n".join([start, "", f"*Generated {when} from `{out}` by `scripts/sweep.py --docs`.*", *body, "",
                           *pictures, "", end])
        i, j = text.index(start), text.index(end) + len(end)
        text = text[:i] + block + text[j:]
    tmp = doc.with_name(doc.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(doc)
