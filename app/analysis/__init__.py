"""Pure statistics for AssistLab studies (numpy/scipy only; no web, no database).

Modules
-------
anova
    Between-subjects (1-3 factors, SS type 1/2/3), repeated-measures (1-3 within
    factors, the randomized block included) and mixed ANOVA with sphericity.
nonparametric
    Friedman with Kendall's W, pairwise Wilcoxon signed-rank tests, Holm.
interval_bias
    The order (interval) bias of two-interval comparisons.
posthoc
    Pairwise paired t tests (Holm, Benjamini-Hochberg), Cohen's d_z and partial eta
    squared with noncentral-t and noncentral-F intervals.
psychometric
    Binomial maximum-likelihood psychometric functions with a parametric bootstrap.
perceived_weight
    The descending reference series and censored summaries.
tables
    The chapter's summary tables over plain records.
tracks
    Adaptive tracks of a subject × condition as the report's psychometric row.
confirmation
    The confirmation test of an optimized assist (paired t, Wilcoxon, d_z).
apa
    APA-style text for the report.
"""

from .anova import ERROR_VARIANCE_RTOL, ROW_KEYS, AnovaResult, anova
from .apa import format_chi2, format_f, format_m_sd, format_p, format_paired, format_t, no_leading_zero
from .confirmation import ARMS, ConfirmationResult, PairedComparison, confirmation_test, paired_comparison
from .interval_bias import OrderBias, comparison_heavier, order_bias
from .nonparametric import (
    FriedmanResult,
    PairwiseResult,
    adjust_pvalues,
    friedman,
    pairwise_wilcoxon,
    signed_rank_test,
)
from .perceived_weight import (
    CENSORED,
    JUDGEMENTS,
    PerceivedWeightSummary,
    SeriesEstimate,
    series_estimate,
    summarize_perceived_weight,
)
from .posthoc import NP2_CI_LEVEL, PairwiseTTestResult, dz_confint, pairwise_ttests, partial_eta_squared_ci
from .psychometric import PsychometricFit, fit_psychometric, pool_trials
from .tables import (
    CONDITION_KEYS,
    CRITERIA,
    G,
    ManeuverabilityTable,
    compare_experiments,
    criterion_scores,
    describe,
    force_excess,
    force_excess_summary,
    maneuverability_table,
    measure_table,
    perceived_weight_table,
    within_design,
)
from .tracks import PSYCHOMETRIC_ROW_KEYS, psychometric_row, track_reversals

__all__ = [
    "ROW_KEYS",
    "ERROR_VARIANCE_RTOL",
    "AnovaResult",
    "anova",
    "FriedmanResult",
    "PairwiseResult",
    "adjust_pvalues",
    "friedman",
    "pairwise_wilcoxon",
    "signed_rank_test",
    "ARMS",
    "ConfirmationResult",
    "PairedComparison",
    "confirmation_test",
    "paired_comparison",
    "OrderBias",
    "order_bias",
    "comparison_heavier",
    "NP2_CI_LEVEL",
    "PairwiseTTestResult",
    "pairwise_ttests",
    "dz_confint",
    "partial_eta_squared_ci",
    "PsychometricFit",
    "fit_psychometric",
    "pool_trials",
    "PSYCHOMETRIC_ROW_KEYS",
    "psychometric_row",
    "track_reversals",
    "CENSORED",
    "JUDGEMENTS",
    "PerceivedWeightSummary",
    "SeriesEstimate",
    "series_estimate",
    "summarize_perceived_weight",
    "CONDITION_KEYS",
    "CRITERIA",
    "G",
    "ManeuverabilityTable",
    "compare_experiments",
    "criterion_scores",
    "describe",
    "force_excess",
    "force_excess_summary",
    "maneuverability_table",
    "measure_table",
    "perceived_weight_table",
    "within_design",
    "format_chi2",
    "format_f",
    "format_m_sd",
    "format_p",
    "format_paired",
    "format_t",
    "no_leading_zero",
]
