"""The study's statistics over a Table I sweep (`exolab sweep`'s records), as the study reports them.

- one-way ANOVA per factor (decoder, N-way, K-shot) on the final query MSE after adaptation, every seed of every
  configuration one observation (scipy.stats.f_oneway), with Tukey's HSD between the factor's levels
  (statsmodels' pairwise_tukeyhsd);
- per configuration, the paired t-test of the query MSE before against after adaptation over seeds, Bonferroni-
  corrected over the configurations (statsmodels' multipletests), with Cohen's d of the paired differences
  (mean of before − after over their SD; positive: adaptation lowered the loss).
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.stats

FACTORS = ("decoder", "ways", "shots")


def _ok(records: list[dict]) -> list[dict]:
    return [r for r in records if r.get("status") == "ok"]


def factor_anova(records: list[dict]) -> dict:
    """{factor: {"F", "p", "levels": {level: mean}, "tukey": [{"a", "b", "meandiff", "p_adj", "reject"}]}} for each
    factor with at least two levels; a factor with one level is left out."""
    from statsmodels.stats.multicomp import pairwise_tukeyhsd

    rows = [(r, float(v)) for r in _ok(records) for v in np.ravel(r["final_mse"])]
    out = {}
    for f in FACTORS:
        labels = np.array([str(r[f]) for r, _ in rows])
        y = np.array([v for _, v in rows])
        levels = sorted(set(labels), key=lambda s: (len(s), s))
        if len(levels) < 2:
            continue
        groups = [y[labels == lv] for lv in levels]
        if min(len(g) for g in groups) < 2:
            raise ValueError(f"ANOVA over {f} needs at least 2 observations per level (seeds × configurations), got "
                             f"{ {lv: len(g) for lv, g in zip(levels, groups, strict=True)} }: run more seeds")
        anova = scipy.stats.f_oneway(*groups)
        tk = pairwise_tukeyhsd(y, labels)
        pairs = [{"a": str(a), "b": str(b), "meandiff": float(d), "p_adj": float(p), "reject": bool(rej)}
                 for (a, b), d, p, rej in zip(itertools.combinations(tk.groupsunique, 2), tk.meandiffs, tk.pvalues,
                                              tk.reject, strict=True)]
        out[f] = {"F": float(anova.statistic), "p": float(anova.pvalue), "n": int(len(y)),
                  "levels": {lv: float(g.mean()) for lv, g in zip(levels, groups, strict=True)}, "tukey": pairs}
    return out


def adaptation_tests(records: list[dict]) -> list[dict]:
    """Per configuration: before − after over seeds, paired t, Bonferroni-adjusted p over the configurations,
    Cohen's d (mean difference / SD of the differences). Needs ≥ 2 seeds."""
    from statsmodels.stats.multitest import multipletests

    rows = []
    for r in _ok(records):
        b, a = np.ravel(r["before_mse"]).astype(float), np.ravel(r["final_mse"]).astype(float)
        if len(a) < 2:
            raise ValueError(f"{r['decoder']} {r['ways']}-way {r['shots']}-shot has {len(a)} seed: the paired t-test "
                             "needs at least 2")
        d = b - a
        same = bool(np.all(d == 0))
        t = (np.nan, 1.0) if same else scipy.stats.ttest_rel(b, a)
        sd = d.std(ddof=1)
        rows.append({"decoder": r["decoder"], "ways": r["ways"], "shots": r["shots"], "before": float(b.mean()),
                     "after": float(a.mean()), "t": float(t[0]), "p": float(t[1]),
                     "cohens_d": float(d.mean() / sd) if sd > 0 else (0.0 if same else float("inf"))})
    if rows:
        adj = multipletests([r["p"] for r in rows], method="bonferroni")[1]
        for r, p in zip(rows, adj, strict=True):
            r["p_bonferroni"] = float(p)
    return rows


def format_statistics(records: list[dict]) -> str:
    """Markdown: the ANOVA and Tukey tables per factor and the before/after tests per configuration."""
    lines = ["## Statistics (the study's: one-way ANOVA per factor, Tukey HSD; paired t before/after, Bonferroni)",
             ""]
    for f, a in factor_anova(records).items():
        lines += [f"**{f}**: F = {a['F']:.3g}, p = {a['p']:.3g} (n = {a['n']} seed × configuration losses); means "
                  + ", ".join(f"{lv} {m:.4g}" for lv, m in a["levels"].items()), "",
                  "| a | b | mean b − a | Tukey p (adj.) | differ at 0.05 |", "|---|---|---|---|---|"]
        lines += [f"| {t['a']} | {t['b']} | {t['meandiff']:+.4g} | {t['p_adj']:.3g} | "
                  f"{'yes' if t['reject'] else 'no'} |" for t in a["tukey"]]
        lines.append("")
    rows = adaptation_tests(records)
    if rows:
        lines += ["Adaptation per configuration (query MSE before → after, over seeds):", "",
                  "| decoder | N-way | K-shot | before | after | t | p | p (Bonferroni) | Cohen's d |",
                  "|---|---|---|---|---|---|---|---|---|"]
        lines += [f"| {r['decoder']} | {r['ways']} | {r['shots']} | {r['before']:.4g} | {r['after']:.4g} | "
                  f"{r['t']:.3g} | {r['p']:.3g} | {r['p_bonferroni']:.3g} | {r['cohens_d']:.3g} |" for r in rows]
    return "\n".join(lines) + "\n"
