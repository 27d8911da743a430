"""The study's statistics over a sweep's records: ANOVA + Tukey per factor, paired t before/after with Bonferroni."""

import numpy as np
import pytest

from exolab import sweep_stats


def _records(shot_effect: float, seeds: int = 5, seed: int = 0):
    rng = np.random.default_rng(seed)
    recs = []
    for dec in ("attention_cnn_lstm", "bilstm"):
        for n in (5, 10):
            for k in (1, 2, 4):
                after = 0.5 - shot_effect * k + 0.01 * rng.normal(size=seeds)
                recs.append({"status": "ok", "decoder": dec, "ways": n, "shots": k, "final_mse": after.tolist(),
                             "before_mse": (after + 0.05 + 0.01 * rng.normal(size=seeds)).tolist()})
    recs.append({"status": "n/a", "decoder": "bilstm", "ways": 10, "shots": 5, "reason": "too few shots"})
    return recs


def test_anova_finds_the_factor_that_matters_and_not_the_others():
    a = sweep_stats.factor_anova(_records(shot_effect=0.05))
    assert a["shots"]["p"] < 1e-6 and a["decoder"]["p"] > 0.01 and a["ways"]["p"] > 0.01
    assert a["shots"]["n"] == 60 and len(a["shots"]["tukey"]) == 3  # 3 levels → 3 pairs; the N/A record left out
    one_four = next(t for t in a["shots"]["tukey"] if (t["a"], t["b"]) == ("1", "4"))
    assert one_four["reject"] and one_four["meandiff"] == pytest.approx(-0.15, abs=0.01)  # mean(4) − mean(1)
    assert not sweep_stats.factor_anova(_records(shot_effect=0.0))["shots"]["tukey"][0]["reject"]


def test_adaptation_tests_are_paired_bonferroni_corrected_with_cohens_d():
    rows = sweep_stats.adaptation_tests(_records(0.05))
    assert len(rows) == 12 and all(r["before"] > r["after"] and r["cohens_d"] > 1 for r in rows)
    assert all(r["p_bonferroni"] == pytest.approx(min(1.0, 12 * r["p"])) for r in rows)
    text = sweep_stats.format_statistics(_records(0.05))
    assert "Tukey" in text and "Bonferroni" in text and "| bilstm | 10 | 4 |" in text
    with pytest.raises(ValueError, match="at least 2"):
        sweep_stats.adaptation_tests(_records(0.05, seeds=1))
