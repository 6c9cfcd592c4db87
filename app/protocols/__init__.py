"""Experiment protocols: schema, presets, conditions, counterbalanced schedules (pure).

Adaptive trials
---------------
A protocol with an adaptive instrument (``instruments.staircase``, ``.quest`` or
``.method_of_limits``) runs one :mod:`app.procedures` procedure per condition; the
schedule gives each condition ``protocol.slots_per_condition`` slots (the run's most
trials). What a server stores and calls:

- per trial, its **stimulus**: before the trial runs, ``adaptive_run(protocol,
  condition_key, session_seed=session.seed, trials=[answers of each earlier completed
  trial of that condition, in slot order])``; ``run.next.to_dict()`` (condition_key,
  method, comparison, index, track, level_kg, interval, reference_label, series) is
  stored and kept; ``run.next is None`` means the condition's run is over and the slot
  is not run;
- the rig renders ``rendered_lifts(protocol, stimulus)`` (two lifts) for a rendered
  comparison; for reference weights the runner hands over ``reference_label``;
- ``next_prompt``, ``validate_answer`` and ``trial_complete`` take ``stimulus=``; the
  trial's one judgement is ``weight_judgement`` (reference) or ``interval_judgement``
  (``"heavier": "first" | "second"``);
- ``run.records`` gives each answered trial's level, track, interval and whether the
  comparison was judged heavier, for the analysis and the exports.

Optimize trials
---------------
A protocol with ``optimize`` searches each box size's best assist setting
(docs/optimize.md): before a search trial of ``optimize|size=<box>`` runs, the server
calls ``optimize_run(protocol, box, session_seed=..., trials=[OptimizeTrial(point,
answers, metrics) of each counted earlier search trial of that box])`` and stores
``run.next.to_dict()`` (what the rig renders is its ``masses``); a confirmation slot
(``optimize-best|size=<box>`` or the ``compare_with`` condition) stores
``confirm_stimulus(protocol, run, "recommended" | "fixed").to_dict()``.

Nothing else is adaptive state: the seed is :func:`derive_adaptive_seed` of the session
seed and the condition key, and a replay of the same answers gives the same stimuli.
docs/protocols.md has the details.
"""

from app.protocols.adaptive import (
    AdaptiveRun,
    AdaptiveStimulus,
    adaptive_run,
    comparison_mass,
    derive_adaptive_seed,
    procedure_answer,
    rendered_lifts,
)
from app.protocols.designs import (
    latin_square,
    latin_square_row,
    longest_run,
    run_limit_feasible,
    williams_rows,
    williams_square,
    williams_square_row,
)
from app.protocols.errors import AnswerRejected, ProtocolError, ScheduleError, UnknownPreset
from app.protocols.instruments import (
    CRITERION_LABELS,
    INTERVAL_LABELS,
    JUDGEMENT_LABELS,
    MANEUVERABILITY_SCALE,
    PERFORMANCE_SCALE,
    Choice,
    Prompt,
    SeriesOutcome,
    WeightResult,
    constant_stimuli_order,
    next_prompt,
    required_instruments,
    series_outcome,
    trial_complete,
    upcoming_prompts,
    validate_answer,
    weight_result,
)
from app.protocols.optimize import (
    OptimizeRun,
    OptimizeStimulus,
    OptimizeTrial,
    Recommendation,
    Surface,
    confirm_stimulus,
    derive_optimize_seed,
    objective_terms,
    objective_value,
    optimize_run,
    ordered_point,
)
from app.protocols.presets import CHAPTER_BOXES, CHAPTER_REFERENCES_KG, PRESETS, Preset, get_preset
from app.protocols.schedule import (
    SCHEDULE_VERSION,
    Schedule,
    ScheduleSlot,
    build_schedule,
    build_session_schedule,
    derive_session_seed,
    derive_trial_seed,
    schedule_canonical_json,
    schedule_sha256,
)
from app.protocols.schema import (
    ADAPTIVE_METHODS,
    DEFAULT_CRITERIA,
    MAX_CONDITIONS,
    MAX_TRIALS,
    OPTIMIZE_PARAMETERS,
    AdaptiveInstrument,
    BoxSize,
    Comparison,
    Condition,
    ConstantMass,
    ExponentialMass,
    FidelityLimits,
    FieldProblem,
    Instruments,
    LimitsInstrument,
    MassCondition,
    OptimizeConfirmation,
    OptimizeObjective,
    OptimizeSpec,
    Order,
    PerformanceInstrument,
    Protocol,
    QuestGrid,
    QuestInstrument,
    RigParameters,
    StaircaseInstrument,
    StaircaseTrack,
    StepChange,
    WeightEstimationInstrument,
    canonical_json,
    validation_problems,
)

__all__ = [
    # schema
    "Protocol",
    "MassCondition",
    "ConstantMass",
    "ExponentialMass",
    "BoxSize",
    "RigParameters",
    "Instruments",
    "PerformanceInstrument",
    "WeightEstimationInstrument",
    "Comparison",
    "StaircaseInstrument",
    "StaircaseTrack",
    "StepChange",
    "QuestInstrument",
    "QuestGrid",
    "LimitsInstrument",
    "AdaptiveInstrument",
    "ADAPTIVE_METHODS",
    "Order",
    "OptimizeSpec",
    "OptimizeObjective",
    "OptimizeConfirmation",
    "OPTIMIZE_PARAMETERS",
    "FidelityLimits",
    "Condition",
    "DEFAULT_CRITERIA",
    "MAX_CONDITIONS",
    "MAX_TRIALS",
    "canonical_json",
    "FieldProblem",
    "validation_problems",
    # presets
    "Preset",
    "PRESETS",
    "get_preset",
    "CHAPTER_BOXES",
    "CHAPTER_REFERENCES_KG",
    # schedules
    "SCHEDULE_VERSION",
    "Schedule",
    "ScheduleSlot",
    "build_schedule",
    "build_session_schedule",
    "derive_session_seed",
    "derive_trial_seed",
    "schedule_canonical_json",
    "schedule_sha256",
    "latin_square",
    "latin_square_row",
    "williams_square",
    "williams_square_row",
    "williams_rows",
    "longest_run",
    "run_limit_feasible",
    # instruments
    "MANEUVERABILITY_SCALE",
    "PERFORMANCE_SCALE",
    "CRITERION_LABELS",
    "JUDGEMENT_LABELS",
    "INTERVAL_LABELS",
    "Choice",
    "Prompt",
    "SeriesOutcome",
    "WeightResult",
    "series_outcome",
    "constant_stimuli_order",
    "required_instruments",
    "next_prompt",
    "upcoming_prompts",
    "validate_answer",
    "trial_complete",
    "weight_result",
    # adaptive trials
    "AdaptiveStimulus",
    "AdaptiveRun",
    "adaptive_run",
    "derive_adaptive_seed",
    "procedure_answer",
    "comparison_mass",
    "rendered_lifts",
    # optimize trials
    "OptimizeTrial",
    "OptimizeStimulus",
    "Recommendation",
    "Surface",
    "OptimizeRun",
    "derive_optimize_seed",
    "ordered_point",
    "objective_terms",
    "objective_value",
    "optimize_run",
    "confirm_stimulus",
    # errors
    "ProtocolError",
    "UnknownPreset",
    "ScheduleError",
    "AnswerRejected",
]
