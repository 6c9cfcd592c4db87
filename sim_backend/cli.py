"""`assistlab simulate ...`: one virtual-subject trial, its metrics, optional CSV and figure."""

from __future__ import annotations

import argparse
import json
import sys

from .metrics import trial_metrics
from .params import AssistParams, ConstantMass, ExponentialMass
from .simulate import simulate
from .subjects import BOXES, VirtualSubject

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """Build the ``simulate`` argument parser.

    Returns
    -------
    argparse.ArgumentParser
        The parser.
    """
    ap = argparse.ArgumentParser(prog="assistlab simulate", description="Simulate one power-assist trial.")
    ap.add_argument("--m1", type=float, default=0.5, help="inertial mass m1, kg (constant law; final of novel)")
    ap.add_argument("--m2", type=float, default=0.03, help="resistive mass m2, kg")
    ap.add_argument("--size", choices=sorted(BOXES), default="medium", help="box size")
    ap.add_argument("--law", choices=("constant", "novel"), default="constant", help="mass law")
    ap.add_argument("--final", type=float, default=None, help="final m1 of the novel law (default --m1), kg")
    ap.add_argument("--amplitude", type=float, default=6.0, help="novel law amplitude, kg")
    ap.add_argument("--rate", type=float, default=6.0, help="novel law rate, 1/s")
    ap.add_argument("--subject-seed", type=int, default=0, help="virtual subject seed")
    ap.add_argument("--duration", type=float, default=5.0, help="trial length, s")
    ap.add_argument("--gain", type=float, default=50.0, help="position gain G, 1/s")
    ap.add_argument("--servo-tau", type=float, default=0.01, help="servo time constant, s")
    ap.add_argument("--json", action="store_true", help="print the metrics as JSON")
    ap.add_argument("--out", default=None, help="write the samples to this CSV")
    ap.add_argument("--plot", default=None, help="write the four-panel figure (png/svg/pdf)")
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run the ``simulate`` subcommand.

    Parameters
    ----------
    argv : list of str, optional
        Arguments after ``simulate`` (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status: 0 ok, 1 the run faulted, 2 bad arguments.
    """
    args = build_parser().parse_args(argv)
    try:
        params = AssistParams(m2=args.m2, gain=args.gain, servo_tau=args.servo_tau)
        if args.law == "novel":
            final = args.final if args.final is not None else args.m1
            law = ExponentialMass(final=final, amplitude=args.amplitude, rate=args.rate)
        else:
            law = ConstantMass(args.m1)
        subject = VirtualSubject(args.subject_seed, args.size)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    res = simulate(params, law, subject, args.duration)
    metrics = trial_metrics(res).as_dict()
    if args.json:
        print(json.dumps({"params": params.to_dict(), "law": law.to_dict(), "metrics": metrics}, indent=2))
    else:
        print(f"law {law.to_dict()}  m2 {params.m2} kg  box {args.size}  subject {args.subject_seed}")
        for key, value in metrics.items():
            print(f"{key:32s} {value:.6g}" if isinstance(value, float) else f"{key:32s} {value}")
    if args.out:
        res.to_csv(args.out)
    if args.plot:
        # matplotlib takes about 2 s to import: only a --plot run pays for it
        from .plotting import plot_trial  # noqa: PLC0415

        plot_trial(res, args.plot, title=f"{args.law} m1={args.m1} m2={args.m2} {args.size}")
    return 0 if res.fault is None else 1
