"""`ndido-sim run` and `ndido-sim compare` as a user calls them: real child processes."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

RUN_KEYS = {
    "scenario",
    "law",
    "vehicle",
    "plant",
    "sensors",
    "diverged",
    "divergence_reason",
    "sim_time_s",
    "wall_time_s",
    "metrics",
}
METRIC_KEYS = {
    "rmse_alpha_deg",
    "peak_q_deg_s",
    "peak_p_deg_s",
    "max_alpha_deg",
    "settling_rmse_alpha_deg",
    "final_alpha_deg",
    "saturation_inner_elevon_left",
}


def ndido_sim(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ndido_sim.cli", *args], capture_output=True, text=True, timeout=300, check=False
    )


def test_run_json_plot_and_csv(tmp_path):
    plot, table = tmp_path / "pulse.png", tmp_path / "pulse.csv"
    result = ndido_sim(
        "run",
        "rig-aoa-pulse",
        "--law",
        "ndi-do",
        "--plant",
        "design",
        "--json",
        "--plot",
        str(plot),
        "--csv",
        str(table),
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)  # stdout holds the JSON object alone
    assert set(report) >= RUN_KEYS
    assert set(report["metrics"]) >= METRIC_KEYS
    assert report["scenario"] == "rig-aoa-pulse" and report["vehicle"] == "scale-model"
    assert report["plant"] == "design" and report["sensors"] == "perfect"
    assert report["diverged"] is False and report["divergence_reason"] is None
    assert report["sim_time_s"] == pytest.approx(15.0)
    assert 60.0 < report["metrics"]["max_alpha_deg"] < 125.0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with table.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1500
    assert "flying rig-aoa-pulse" in result.stderr  # progress goes to stderr


def test_compare_reports_ndi_do_against_ndi():
    result = ndido_sim("compare", "aoa-pulse", "--laws", "ndi,ndi-do", "--json")
    assert result.returncode == 0, result.stderr
    document = json.loads(result.stdout)
    assert set(document["runs"]) == {"ndi", "ndi-do"}
    assert "rmse_alpha_deg" in document["ndi_do_vs_ndi"]
    ndi, ndido = (document["runs"][law]["metrics"]["rmse_alpha_deg"] for law in ("ndi", "ndi-do"))
    assert document["ndi_do_vs_ndi"]["rmse_alpha_deg"] == pytest.approx((ndido - ndi) / ndi)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "barrel-roll"], "unknown scenario 'barrel-roll'"),
        (["run", "cobra", "--law", "pid"], "unknown law 'pid'"),
        (["run", "cobra", "--aero-moment-scale", "-1"], "above -1"),
        (["run", "cobra", "--mass-scale", "-2.5"], "above -1"),
        (["run", "cobra", "--aero-moment-scale", "inf"], "finite"),
        (["run", "cobra", "--plot", "/no/such/folder/x.png"], "does not exist"),
        (["run", "cobra", "--plot", "figure.svg"], ".png"),
        (["run", "rig-aoa-pulse", "--vehicle", "full-scale"], "rig"),
        (["compare", "cobra", "--laws", "ndi,ndi"], "distinct"),
        (["compare", "cobra", "--laws", "ndi,lqr"], "unknown law 'lqr'"),
    ],
)
def test_bad_input_exits_2_with_the_reason(args, message):
    result = ndido_sim(*args)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr
    assert result.stdout == ""


def test_malformed_scenario_file_exits_2(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('vehicle = "full-scale"\nmode = "loops"\nduration_s = 5.0\n[[segment]]\nstart_s = 0.0\n')
    result = ndido_sim("run", str(path))
    assert result.returncode == 2
    assert "mine.toml" in result.stderr and "mode" in result.stderr


def test_a_users_scenario_file_flies(tmp_path):
    path = tmp_path / "hold.toml"
    path.write_text(
        'name = "hold"\nvehicle = "full-scale"\nmode = "rates"\nduration_s = 3.0\n'
        "[initial]\nspeed_m_s = 180.0\n[[segment]]\nstart_s = 0.0\nq_deg_s = 2.0\n"
    )
    result = ndido_sim("run", str(path), "--law", "ndi", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["scenario"] == "hold" and not report["diverged"]
    assert report["metrics"]["rmse_q_deg_s"] < 1.0
