"""The simulate CLI and the four-panel figure."""

import numpy as np

from sim_backend import AssistParams, ConstantMass, VirtualSubject, simulate
from sim_backend.cli import main
from sim_backend.plotting import plot_trial, trial_svg


def test_cli_writes_csv_and_plot(tmp_path, capsys):
    out, fig = tmp_path / "trial.csv", tmp_path / "trial.png"
    rc = main(
        [
            "--m1",
            "0.5",
            "--m2",
            "0.03",
            "--size",
            "medium",
            "--law",
            "novel",
            "--subject-seed",
            "3",
            "--duration",
            "5",
            "--out",
            str(out),
            "--plot",
            str(fig),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "peak_load_force" in text and "exponential" in text
    header = out.read_text().splitlines()[0]
    assert header == "t,force,xd,vd,x,v,vc,m1,a"
    assert np.loadtxt(out, delimiter=",", skiprows=1).shape == (5001, 9)
    assert fig.stat().st_size > 10_000


def test_cli_rejects_bad_values(capsys):
    assert main(["--m1", "-1"]) == 2
    assert "m1 must be > 0" in capsys.readouterr().err


def test_svg_render():
    res = simulate(AssistParams(), ConstantMass(0.5), VirtualSubject(0), 5.0)
    svg = trial_svg(res, title="t")
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    assert plot_trial(res).axes and len(plot_trial(res).axes) == 4
