"""What the session runner shows of an optimize session: per box size the search's progress,
its current best with its uncertainty and the model's map, read from the database alone."""

from __future__ import annotations

from dataclasses import dataclass

from markupsafe import Markup
from sqlalchemy.orm import Session

from app.dashboard.surface_svg import UNITS, surface_map
from app.protocols import Protocol, Recommendation, ordered_point
from app.responses import optimize
from app.sessions.models import ExperimentSession, Trial


@dataclass
class ParameterLine:
    name: str
    value: float
    low: float
    high: float
    unit: str


@dataclass
class OptimizeBox:
    """One box size's search as the runner shows it."""

    box: str
    budget: int
    searched: int
    confirm_total: int
    confirmed: int
    recommended: Recommendation | None
    parameters: list[ParameterLine]
    surface: Markup | None
    current: bool

    @property
    def percent(self) -> int:
        return round(100 * self.searched / self.budget) if self.budget else 0


def _parameters(recommended: Recommendation | None) -> list[ParameterLine]:
    if recommended is None:
        return []
    out = []
    for name, value in recommended.point.items():
        lo, hi = recommended.interval.get(name, (value, value))
        out.append(ParameterLine(name, float(value), float(lo), float(hi), UNITS.get(name, "")))
    return out


def optimize_boxes(
    db: Session, protocol: Protocol, session: ExperimentSession, attempts: list[Trial], trial: Trial | None
) -> list[OptimizeBox]:
    """Every box size's search, in the schedule's order; the box of ``trial`` is ``current``.

    A box with completed search trials has its run replayed (a model fit, remembered by
    its input: `app.responses.optimize.replay`); a box not yet started shows its empty
    progress bar.
    """
    spec = protocol.optimize
    assert spec is not None
    live = [t for t in attempts if not t.superseded]
    order: list[str] = []
    for t in sorted(live, key=lambda t: t.slot):
        size = t.condition["size"]
        if size not in order:
            order.append(size)
    current_box = trial.condition["size"] if trial is not None else None
    boxes = []
    for size in order:
        search_key = optimize.search_key(size)
        searched = [t for t in live if t.condition_key == search_key and t.state == "complete"]
        confirm = [t for t in live if t.condition["size"] == size and t.condition_key != search_key]
        recommended, surface = None, None
        if searched:
            run = optimize.box_run(db, protocol, session, size)
            recommended = run.recommended
            if run.surface is not None:
                s = run.surface
                by_slot = sorted(searched, key=lambda t: t.slot)
                tried = [
                    (float(p[s.x]), float(p[s.y]))
                    for t in by_slot
                    if s.x in (p := (t.stimulus or {}).get("point") or {}) and s.y in p
                ]
                best = None
                if recommended is not None and s.x in recommended.point and s.y in recommended.point:
                    best = (float(recommended.point[s.x]), float(recommended.point[s.y]))
                surface = surface_map(
                    s.x, s.y, s.xs, s.ys, s.mean, tried=tried, best=best, ident=f"surface-{len(boxes)}"
                )
        boxes.append(
            OptimizeBox(
                box=size,
                budget=spec.budget,
                searched=len(searched),
                confirm_total=len(confirm),
                confirmed=sum(1 for t in confirm if t.state == "complete"),
                recommended=recommended,
                parameters=_parameters(recommended),
                surface=surface,
                current=size == current_box,
            )
        )
    return boxes


def trial_setting_text(protocol: Protocol, trial: Trial) -> str:
    """What an optimize trial runs (the runner only; the tablet never shows it)."""
    spec = protocol.optimize
    assert spec is not None
    c, s = trial.condition, trial.stimulus
    search = c.get("optimize") == "search"
    if s is None:
        if search:
            return (
                f"Search trial {trial.repetition + 1} of {spec.budget} · {c['size']} box: "
                "the setting is proposed when the trial runs"
            )
        if c.get("optimize") == "best":
            return f"Confirmation (blinded) · {c['size']} box: the recommended setting, set when the trial runs"
        return f"Confirmation (blinded) · {c['size']} box: the fixed set {c['mass_name']}"
    point = " · ".join(
        f"{name} = {value:.4g} {UNITS.get(name, '')}".strip() for name, value in ordered_point(s["point"]).items()
    )
    if not point:  # the fixed arm: its mass set
        m = s["masses"]
        point = (
            f"m1 = {m['m1']:.4g} kg · m2 = {m['m2']:.4g} kg"
            if m.get("kind", "constant") == "constant"
            else f"m1 = {m['amplitude']:.4g}·e^(−{m['rate']:.4g}t) + {m['final']:.4g} kg · m2 = {m['m2']:.4g} kg"
        )
    if s["phase"] == "search":
        head = f"Search trial {int(s['proposal']) + 1} of {spec.budget}"
    else:
        head = f"Confirmation (blinded) · {'recommended setting' if s['arm'] == 'recommended' else 'fixed set'}"
    prediction = ""
    if s.get("predicted") is not None:
        sd = s.get("predicted_sd")
        prediction = f" · predicted {s['predicted']:.2f}" + (f" ± {sd:.2f}" if sd is not None else "")
    return f"{head} · {point} · {c['size']} box{prediction}"


def attempt_text(trial: Trial) -> str:
    """An optimize trial's line in the Attempts table: its phase, and the setting it ran."""
    s = trial.stimulus or {}
    point = ", ".join(f"{name} = {value:.4g}" for name, value in (s.get("point") or {}).items())
    if s.get("phase") == "search":
        return f"search {int(s['proposal']) + 1} · {point} · {trial.condition['size']}"
    arm = "recommended" if s.get("arm") == "recommended" else "fixed set"
    return f"confirmation · {arm} · {trial.condition['size']}"
