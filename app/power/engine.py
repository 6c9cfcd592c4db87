"""Monte Carlo power of a protocol's analysis: fresh virtual cohorts through the vectorised batch.

A simulated study draws a fresh cohort of virtual subjects (``sim_backend``'s calibrated
population), runs every condition of the protocol for each of them in one
``simulate_batch`` call, answers the weight instrument as the dry runs' virtual subjects
do, and then runs the tests the report runs on that data: each effect of the repeated
measures ANOVA of every motion measure (the report's within factors, the
Greenhouse-Geisser p where epsilon < 1), the perceived weight's size × subject ANOVA,
for a protocol with exponential m1 laws the paired comparison of each law with the
mass set of its final m1 (the ``analyze --compare`` tables), and for an adaptive
protocol the repeated-measures ANOVA of the per-subject PSE and JND (each subject runs
the staircases or QUEST+ of every condition as the dry runs' observer), simulated on
the same subjects. Study ``i`` is seeded from ``(seed, i)`` by SHA-256 alone, so its outcome is
the same whichever process runs it.

Several sample sizes share a study's cohort: the analysis at N uses the study's first N
subjects (each still a fresh cohort of N; the curves get common random numbers).
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any
from typing import Protocol as TypingProtocol

import numpy as np
from scipy import stats

from app.analysis import anova, series_estimate, within_design
from app.procedures import replay, run_staircase
from app.protocols import Protocol
from sim_backend import DEFAULT_COHORT, AssistParams, Box, ConstantMass, ExponentialMass, VirtualSubject
from sim_backend.batch import simulate_batch

__all__ = [
    "MOTION_MEASURES",
    "PSYCHOMETRIC_MEASURES",
    "PowerTest",
    "StudyTally",
    "PowerResult",
    "ProtocolSimulator",
    "StudySimulator",
    "study_seed",
    "derive_seed",
    "simulate_studies",
    "power_result",
    "chunk_bounds",
    "CHUNK_STUDIES",
]

#: The motion measures the report analyses (Tables 3-5), with their titles there.
MOTION_MEASURES = {
    "peak_load_force": "Peak load force (N)",
    "peak_velocity": "Peak velocity (m/s)",
    "peak_acceleration": "Peak acceleration (m/s²)",
}
PERCEIVED = ("perceived_weight_kg", "Perceived weight (kg)")
#: An adaptive protocol's psychometric results, per subject × condition, tested like the
#: motion measures (a repeated-measures ANOVA over the within factors).
PSYCHOMETRIC_MEASURES = {"pse_kg": "PSE (kg)", "jnd_kg": "JND (kg)"}
#: Level of the Monte Carlo interval of a power (Clopper-Pearson).
MC_LEVEL = 0.95
#: Level of a paired comparison's interval of the mean difference (the report's t test).
PAIRED_CI_LEVEL = 0.95
#: Studies per task: fixed, so that sums over studies are the same however they are spread.
CHUNK_STUDIES = 10


def derive_seed(*parts: object) -> int:
    """A 63-bit seed from its parts by SHA-256 (``"assistlab-power:a:b:…"``)."""
    text = "assistlab-power:" + ":".join(str(p) for p in parts)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") >> 1


def study_seed(seed: int, study_index: int) -> int:
    """Seed of study ``study_index`` of a power analysis seeded with ``seed``."""
    return derive_seed(int(seed), int(study_index))


@dataclass(frozen=True)
class PowerTest:
    """One test the analysis runs: ``name`` as the report titles it, the ``measure``, the
    ``effect`` (an ANOVA source such as ``"m1_kg × size"`` or a paired comparison), the
    ``kind`` (``"anova"`` or ``"paired"``) and what its interval is (``ci_of``)."""

    name: str
    measure: str
    effect: str
    kind: str
    ci_of: str


@dataclass
class StudyTally:
    """Counts over some studies, per test (rows) and sample size (columns).

    ``significant``: studies whose test had p < alpha; ``tested``: studies in which the
    test could be computed; ``width_sum``: the sum of its interval widths over those.
    """

    significant: np.ndarray
    tested: np.ndarray
    width_sum: np.ndarray
    studies: int

    @classmethod
    def zeros(cls, n_tests: int, n_sizes: int) -> StudyTally:
        return cls(
            np.zeros((n_tests, n_sizes), dtype=np.int64),
            np.zeros((n_tests, n_sizes), dtype=np.int64),
            np.zeros((n_tests, n_sizes)),
            0,
        )

    def add(self, other: StudyTally) -> None:
        self.significant += other.significant
        self.tested += other.tested
        self.width_sum += other.width_sum
        self.studies += other.studies


class StudySimulator(TypingProtocol):
    """What the Monte Carlo loop needs: the tests, and one study's outcomes.

    ``outcomes(seed, sizes, alpha)`` returns ``(p_below_alpha, width)`` arrays of shape
    ``(len(tests), len(sizes))``: True/False or None-as-NaN where the test could not be
    computed; the interval width (NaN where there is none).
    """

    @property
    def tests(self) -> list[PowerTest]: ...

    def outcomes(self, seed: int, sizes: Sequence[int], alpha: float) -> tuple[np.ndarray, np.ndarray]: ...


def chunk_bounds(studies: int, size: int = CHUNK_STUDIES) -> list[tuple[int, int]]:
    """Study index ranges ``[start, stop)`` of the tasks."""
    return [(a, min(a + size, studies)) for a in range(0, studies, size)]


def simulate_studies(
    simulator: StudySimulator, seed: int, sizes: Sequence[int], alpha: float, start: int, stop: int
) -> StudyTally:
    """Simulate studies ``start … stop - 1`` and count their outcomes (one task)."""
    tally = StudyTally.zeros(len(simulator.tests), len(sizes))
    for i in range(start, stop):
        significant, width = simulator.outcomes(study_seed(seed, i), sizes, alpha)
        tested = ~np.isnan(significant)
        tally.significant += np.where(tested, significant, 0.0).astype(np.int64)
        tally.tested += tested
        tally.width_sum += np.where(tested & ~np.isnan(width), width, 0.0)
        tally.studies += 1
    return tally


@dataclass
class PowerResult:
    """Power per test and sample size, with Monte Carlo intervals and expected interval widths."""

    tests: list[PowerTest]
    sizes: list[int]
    tally: StudyTally
    seed: int
    alpha: float
    notes: list[str] = field(default_factory=list)
    #: the assumed PSE/JND change per mass set of an adaptive protocol (`ProtocolSimulator`)
    pse_shift: float = 0.0

    def as_json(self) -> dict[str, Any]:
        """``{"tests": [{"name", "measure", "effect", "by_n": [{"n", "power", "ci", "studies",
        "expected_ci_width"}]}], "seed", "studies", "alpha", "subjects", "pse_shift", "notes"}``."""
        t = self.tally
        out = []
        for i, spec in enumerate(self.tests):
            by_n = []
            for j, n in enumerate(self.sizes):
                k, studies = int(t.significant[i, j]), t.studies
                tested = int(t.tested[i, j])
                by_n.append(
                    {
                        "n": n,
                        "power": k / studies if studies else None,
                        "ci": list(power_interval(k, studies)) if studies else None,
                        "studies": studies,
                        "expected_ci_width": float(t.width_sum[i, j] / tested) if tested else None,
                    }
                )
            out.append(
                {
                    "name": spec.name,
                    "measure": spec.measure,
                    "effect": spec.effect,
                    "kind": spec.kind,
                    "ci_of": spec.ci_of,
                    "by_n": by_n,
                }
            )
        notes = list(self.notes)
        for i, spec in enumerate(self.tests):
            missing = [
                (n, t.studies - int(t.tested[i, j])) for j, n in enumerate(self.sizes) if t.tested[i, j] < t.studies
            ]
            if missing:
                where = ", ".join(f"{k} of {t.studies} studies at N = {n}" for n, k in missing)
                notes.append(
                    f"{spec.name}: not computable in {where} (counted as not significant)"
                    + (
                        "; the perceived weights were censored (outside the references)"
                        if spec.measure == PERCEIVED[0]
                        else ""
                    )
                    + "."
                )
        return {
            "tests": out,
            "seed": self.seed,
            "studies": t.studies,
            "alpha": self.alpha,
            "subjects": list(self.sizes),
            "pse_shift": self.pse_shift,
            "notes": notes,
        }


@functools.lru_cache(maxsize=65536)
def power_interval(significant: int, studies: int, level: float = MC_LEVEL) -> tuple[float, float]:
    """Clopper-Pearson interval of a power estimated as ``significant / studies``."""
    ci = stats.binomtest(significant, studies).proportion_ci(confidence_level=level, method="exact")
    return float(ci.low), float(ci.high)


def power_result(
    simulator: StudySimulator, sizes: Sequence[int], tally: StudyTally, *, seed: int, alpha: float
) -> PowerResult:
    return PowerResult(
        list(simulator.tests),
        list(sizes),
        tally,
        seed,
        alpha,
        list(getattr(simulator, "notes", [])),
        float(getattr(simulator, "pse_shift", 0.0)),
    )


# --------------------------------------------------------------------- the protocol's studies


@dataclass(frozen=True)
class _Cell:
    """One simulated condition: the report's record columns and how to simulate it."""

    columns: dict[str, Any]
    box: Box
    m2: float
    law: Any
    analysed: bool  # False: a comparison's mass set, simulated for the paired tests only


def _law(mass: dict[str, Any]):
    if mass["kind"] == "constant":
        return ConstantMass(m1=float(mass["m1"]))
    return ExponentialMass(
        final=float(mass["final"]),
        amplitude=float(mass["amplitude"]),
        rate=float(mass["rate"]),
        threshold=float(mass["threshold"]),
    )


def _effect_label(source: str) -> str:
    return source.replace(" * ", " × ")


def _decision_p(row: dict[str, Any]) -> float | None:
    """The p the report reads: Greenhouse-Geisser corrected when epsilon < 1."""
    eps = row.get("eps_gg")
    p = row.get("p_gg") if eps is not None and eps < 1 else row.get("p")
    return None if p is None or not math.isfinite(p) else float(p)


class ProtocolSimulator:
    """Studies of a protocol on fresh virtual cohorts (the default calibrated cohort).

    Parameters
    ----------
    protocol : Protocol
        Conditions, instruments, rig overrides and trial length of the studies.
    parallel : bool, default True
        ``simulate_batch`` on numba threads; a Dask worker process runs one thread.
        Both give the same numbers.
    pse_shift : float, default 0.0
        An assumed effect on an adaptive protocol's PSE and JND: the observers' PSE
        and JND in the conditions of the protocol's k-th mass set (k = 0, 1, …) are
        ``(1 + pse_shift) ** k`` times the virtual subject's. 0 simulates the cohort's
        model, under which the perceived weight depends on m2 only (no effect of m1 or
        of the box).
    """

    def __init__(self, protocol: Protocol, *, parallel: bool = True, pse_shift: float = 0.0):
        if not pse_shift > -1:
            raise ValueError("pse_shift must be > -1")
        self.protocol = protocol
        self.parallel = parallel
        self.pse_shift = float(pse_shift)
        self.duration = float(protocol.trial_duration_s)
        self.overrides = protocol.rig.overrides()
        self.notes: list[str] = []
        cells: list[_Cell] = []
        for c in protocol.conditions():
            d = c.to_dict()
            b = d["box"]
            cells.append(
                _Cell(
                    {"mass_law": c.mass_name if d["mass_law"] != "constant" else "constant"}
                    | {"m1_kg": float(d["m1_kg"]), "m2_kg": float(d["m2_kg"]), "size": d["size"]},
                    Box(b["name"], float(b["length_cm"]), float(b["width_cm"]), float(b["height_cm"])),
                    float(d["m2_kg"]),
                    _law(d["mass"]),
                    True,
                )
            )
        self.boxes = list(dict.fromkeys(cell.box for cell in cells))
        records, within = within_design([dict(cell.columns) for cell in cells])
        self.within = within
        # numeric or string arrays (never object): the ANOVA factorizes them with np.unique
        self.factor_levels = [np.asarray([r[f] for r in records]) for f in within]
        # paired comparisons: each exponential law against the mass set of its final m1
        self.pairs: list[tuple[int, int]] = []
        for i, cell in enumerate(list(cells)):
            if isinstance(cell.law, ExponentialMass):
                ref = _Cell(
                    {"mass_law": "constant", "m1_kg": cell.law.final, "m2_kg": cell.m2, "size": cell.columns["size"]},
                    cell.box,
                    cell.m2,
                    ConstantMass(m1=cell.law.final),
                    False,
                )
                cells.append(ref)
                self.pairs.append((i, len(cells) - 1))
        self.cells = cells
        self.analysed = np.array([c.analysed for c in cells])
        self.params = {m2: AssistParams(m2=m2, **self.overrides) for m2 in {c.m2 for c in cells}}
        weight = protocol.instruments.weight_estimation
        self.series_refs: tuple[float, ...] = ()
        self.trials_per_condition = protocol.repetitions
        if weight is not None and weight.method == "descending_series" and protocol.instruments.adaptive is None:
            self.series_refs = tuple(sorted((float(r) for r in weight.references_kg), reverse=True))
        elif weight is not None:
            self.notes.append(
                "The perceived weight by constant stimuli (a psychometric PSE per condition) is not simulated."
            )
        self._psychometric_setup(protocol)
        if protocol.instruments.maneuverability or protocol.instruments.performance:
            self.notes.append("The ratings (maneuverability, performance) get no test in the report, so no power here.")
        self.tests = self._tests()

    def _psychometric_setup(self, protocol: Protocol) -> None:
        """Which adaptive runs are simulated, and how their PSE and JND are read off."""
        instrument, method = protocol.instruments.adaptive, protocol.instruments.adaptive_method
        self.psychometric: str | None = None
        if instrument is None:
            return
        self.notes.append(
            "The motion measures of an adaptive protocol: a virtual operator pushes a condition the same "
            "way on every trial, so one trial per condition gives its cell."
        )
        self.reversal_pair: tuple[str, str] | None = None
        if method == "staircase":
            below = [t.name for t in instrument.tracks if t.target < 0.5]
            above = [t.name for t in instrument.tracks if t.target > 0.5]
            if len(below) == 1 and len(above) == 1:
                self.reversal_pair = (below[0], above[0])
        if not (self.reversal_pair or method == "quest") or not self.within:
            self.notes.append(
                f"The {method} runs (PSE/JND) are not simulated: only interleaved 25 %/75 % staircases and "
                "QUEST+ over two or more conditions are."
            )
            return
        self.psychometric = method
        self.procedure_params = instrument.procedure_params()
        self.rendered = instrument.comparison.kind == "rendered"
        masses = [m.key for m in protocol.mass_conditions]
        self.pse_scales = [(1.0 + self.pse_shift) ** masses.index(c.mass.key) for c in protocol.conditions()]
        estimate = (
            "the mean and half the distance of the 25 % and 75 % tracks' thresholds"
            if method == "staircase"
            else "QUEST+'s posterior means"
        )
        shift = (
            f"an assumed PSE shift of {self.pse_shift:+.0%} per mass set"
            if self.pse_shift
            else "the cohort's model: the perceived weight depends on m2 only, so m1 and the box have no "
            "effect and their tests' rejection rates are false-positive rates"
        )
        self.notes.append(
            f"PSE and JND: each virtual subject runs the protocol's {method} in every condition as the dry "
            f"runs' psychometric observer ({shift}); per subject × condition, PSE and JND are {estimate}, "
            "analysed by a repeated-measures ANOVA over the within factors (with two mass sets, the m1 effect "
            "is the paired t test of the per-subject PSEs averaged over boxes: F = t²)."
        )

    def single_threaded(self) -> ProtocolSimulator:
        """This simulator on one thread (for a Dask worker process)."""
        copy = object.__new__(ProtocolSimulator)
        copy.__dict__.update(self.__dict__)
        copy.parallel = False
        return copy

    # -- the tests, in a fixed order
    def _tests(self) -> list[PowerTest]:
        tests: list[PowerTest] = []
        sources = self._anova_sources(self.within)
        if self.within:
            for m, title in MOTION_MEASURES.items():
                design = f"{title}: {' × '.join(self.within)} (repeated measures)"
                for s in sources:
                    tests.append(PowerTest(f"{design} — {_effect_label(s)}", m, _effect_label(s), "anova", "np2_90"))
        if self.psychometric:
            for m, title in PSYCHOMETRIC_MEASURES.items():
                design = f"{title}: {' × '.join(self.within)} (repeated measures)"
                for s in sources:
                    tests.append(PowerTest(f"{design} — {_effect_label(s)}", m, _effect_label(s), "anova", "np2_90"))
        self.size_levels = list(dict.fromkeys(c.columns["size"] for c in self.cells if c.analysed))
        self.has_perceived = bool(self.series_refs) and len(self.size_levels) >= 2
        if self.has_perceived:
            tests.append(
                PowerTest(
                    f"{PERCEIVED[1]}: size × subject (randomized block) — size",
                    PERCEIVED[0],
                    "size",
                    "anova",
                    "np2_90",
                )
            )
        for m, title in MOTION_MEASURES.items():
            for law_i, ref_i in self.pairs:
                law, ref = self.cells[law_i], self.cells[ref_i]
                effect = (
                    f"{law.columns['mass_law']} vs m1={ref.columns['m1_kg']:g}, m2={ref.columns['m2_kg']:g} "
                    f"({law.columns['size']})"
                )
                tests.append(PowerTest(f"{title}: paired t — {effect}", m, effect, "paired", "mean_diff_95"))
        return tests

    @staticmethod
    def _anova_sources(within: list[str]) -> list[str]:
        out = []
        for k in range(1, len(within) + 1):
            for combo in _combinations(within, k):
                out.append(" * ".join(combo))
        return out

    # -- one study
    def _subject_seeds(self, seed: int, n: int) -> list[int]:
        return [derive_seed(seed, "subject", j) % (2**63) for j in range(n)]

    def outcomes(self, seed: int, sizes: Sequence[int], alpha: float) -> tuple[np.ndarray, np.ndarray]:
        n_max = max(sizes)
        seeds = self._subject_seeds(seed, n_max)
        ncell = len(self.cells)
        sources = []
        for s in seeds:
            by_box = {box: VirtualSubject(s, box, DEFAULT_COHORT) for box in self.boxes}
            sources.extend(by_box[c.box] for c in self.cells)
        params = [self.params[c.m2] for c in self.cells] * n_max
        laws = [c.law for c in self.cells] * n_max
        batch = simulate_batch(params, laws, sources, duration=self.duration, parallel=self.parallel)
        metrics = batch.metrics
        ok = (metrics["fault_code"] == 0).reshape(n_max, ncell)
        values = {m: np.where(ok, metrics[m].reshape(n_max, ncell), np.nan) for m in MOTION_MEASURES}
        perceived = self._perceived(seed, sources, n_max) if self.has_perceived else None
        psychometric = self._psychometric(seed, sources, n_max) if self.psychometric else None
        significant = np.full((len(self.tests), len(sizes)), np.nan)
        width = np.full((len(self.tests), len(sizes)), np.nan)
        for j, n in enumerate(sizes):
            row = 0
            if self.within:
                for m in MOTION_MEASURES:
                    row = self._anova_rows(values[m][:n], alpha, significant, width, row, j)
            if psychometric is not None:
                for table in psychometric:
                    row = self._anova_rows(table[:n], alpha, significant, width, row, j)
            if self.has_perceived:
                self._perceived_anova(perceived, n, alpha, significant, width, row, j)
                row += 1
            for m in MOTION_MEASURES:
                for law_i, ref_i in self.pairs:
                    self._paired(values[m][:n, law_i], values[m][:n, ref_i], alpha, significant, width, row, j)
                    row += 1
        return significant, width

    def _anova_rows(self, table: np.ndarray, alpha, significant, width, row: int, j: int) -> int:
        cols = np.flatnonzero(self.analysed)
        sources = self._anova_sources(self.within)
        n = table.shape[0]
        sub = table[:, cols]
        keep = ~np.isnan(sub)
        data = {
            "subject": np.repeat(np.arange(n), len(cols))[keep.ravel()],
            "value": sub.ravel()[keep.ravel()],
        }
        for f, levels in zip(self.within, self.factor_levels):
            data[f] = np.tile(levels, n)[keep.ravel()]
        try:
            res = anova(data, dv="value", within=self.within, subject="subject")
        except ValueError:
            return row + len(sources)
        rows = {r["source"]: r for r in res.rows}
        for s in sources:
            r = rows.get(s)
            p = None if r is None else _decision_p(r)
            if p is not None:
                significant[row, j] = p < alpha
                lo, hi = r.get("np2_ci_low"), r.get("np2_ci_high")
                if lo is not None and hi is not None:
                    width[row, j] = hi - lo
            row += 1
        return row

    def _psychometric(self, seed: int, sources: list, n_max: int) -> tuple[np.ndarray, np.ndarray]:
        """PSE and JND per subject × condition (NaN where a run gives none), kg.

        Each subject runs the adaptive procedure in every analysed condition, answered by
        `VirtualSubject.comparison_observer` (the dry runs' observer), with its own seeds
        for the run and the observer.
        """
        ncell = len(self.cells)
        pse = np.full((n_max, ncell), np.nan)
        jnd = np.full((n_max, ncell), np.nan)
        for si in range(n_max):
            for k, cell in enumerate(self.cells):
                if not cell.analysed:
                    continue
                observer = sources[si * ncell + k].comparison_observer(
                    self.params[cell.m2],
                    rendered=self.rendered,
                    seed=derive_seed(seed, "observer", si, k),
                    pse_scale=self.pse_scales[k],
                )
                run_seed = derive_seed(seed, "run", si, k)
                if self.reversal_pair is not None:
                    state = run_staircase(self.procedure_params, run_seed, observer.answer)
                    p, w = state.pse_jnd(*self.reversal_pair)
                else:
                    state = replay(self.procedure_params, run_seed, [])
                    while not state.finished:
                        state = state.answer(observer.answer(state.next_trial()))
                    p, w = state.pse, state.jnd
                if p is not None and w is not None:
                    pse[si, k], jnd[si, k] = p, w
        return pse, jnd

    def _perceived(self, seed: int, sources: list, n_max: int) -> np.ndarray:
        """Perceived weight per subject × analysed condition × repetition (NaN: censored).

        Each judgement of the descending series draws its own perceived weight (Weber
        noise around the subject's PSE), as `VirtualSubject.judge_weight` does; the
        series stops at the first "same" or "heavier" (`series_estimate`).
        """
        cols = np.flatnonzero(self.analysed)
        reps = self.trials_per_condition
        refs = np.asarray(self.series_refs)
        rng = np.random.default_rng(derive_seed(seed, "weight"))
        c = DEFAULT_COHORT
        out = np.empty((n_max, len(cols), reps))
        for si in range(n_max):
            bias = sources[si * len(self.cells)].parameters["perceived_bias"]
            pse = np.array([c.perceived_fraction * self.cells[k].m2 * bias for k in cols])
            z = rng.standard_normal((len(cols), reps, len(refs)))
            felt = pse[:, None, None] * np.exp(c.weber_fraction * z)
            same = np.abs(felt - refs) <= c.same_band * refs
            heavier = (felt > refs) & ~same
            stop = same | heavier
            first = np.where(stop.any(axis=2), stop.argmax(axis=2), len(refs))
            for a in range(len(cols)):
                for r in range(reps):
                    i = int(first[a, r])
                    kind = "lighter" if i == len(refs) else ("same" if same[a, r, i] else "heavier")
                    out[si, a, r] = _series_value(self.series_refs, i, kind)
        return out

    def _perceived_anova(self, perceived: np.ndarray, n: int, alpha, significant, width, row: int, j: int) -> None:
        cols = np.flatnonzero(self.analysed)
        sizes = np.array([self.cells[k].columns["size"] for k in cols])
        sub = perceived[:n]
        reps = sub.shape[2]
        keep = ~np.isnan(sub.ravel())
        data = {
            "subject": np.repeat(np.arange(n), len(cols) * reps)[keep],
            "size": np.tile(np.repeat(sizes, reps), n)[keep],
            "value": sub.ravel()[keep],
        }
        try:
            res = anova(data, dv="value", within=["size"], subject="subject")
            r = res.row("size")
        except (ValueError, KeyError):
            return
        p = _decision_p(r)
        if p is not None:
            significant[row, j] = p < alpha
            if r.get("np2_ci_low") is not None and r.get("np2_ci_high") is not None:
                width[row, j] = r["np2_ci_high"] - r["np2_ci_low"]

    @staticmethod
    def _paired(law: np.ndarray, ref: np.ndarray, alpha, significant, width, row: int, j: int) -> None:
        both = ~np.isnan(law - ref)  # subjects with both trials (a faulted run has no metrics)
        d = law[both] - ref[both]
        if d.size < 2:
            return
        sd = float(np.std(d, ddof=1))
        if not sd > 0:
            return
        res = stats.ttest_rel(law[both], ref[both])
        significant[row, j] = float(res.pvalue) < alpha
        half = stats.t.ppf(0.5 + PAIRED_CI_LEVEL / 2, d.size - 1) * sd / math.sqrt(d.size)
        width[row, j] = 2 * half


def _combinations(items: list[str], k: int):
    if k == 0:
        yield ()
        return
    for i, item in enumerate(items):
        for rest in _combinations(items[i + 1 :], k - 1):
            yield (item, *rest)


@functools.lru_cache(maxsize=4096)
def _series_value(refs_desc: tuple[float, ...], stop: int, kind: str) -> float:
    judgements = ("lighter",) * stop + (() if kind == "lighter" else (kind,))
    est = series_estimate(refs_desc, judgements)
    return math.nan if est.censored else float(est.value_kg)


def run_in_process(
    simulator: StudySimulator,
    *,
    sizes: Sequence[int],
    studies: int,
    seed: int,
    alpha: float,
    progress: Callable[[int, int], None] | None = None,
) -> PowerResult:
    """All studies in this process, task by task (the reference the clusters must equal)."""
    tally = StudyTally.zeros(len(simulator.tests), len(sizes))
    for a, b in chunk_bounds(studies):
        tally.add(simulate_studies(simulator, seed, sizes, alpha, a, b))
        if progress is not None:
            progress(tally.studies, studies)
    return power_result(simulator, sizes, tally, seed=seed, alpha=alpha)


__all__ += ["run_in_process", "power_interval"]
