"""``python -m shields.paper`` and ``shields.calibrate``: the files, the dynamics they record, the
features of docs/model.md section 11, and the calibration residuals."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from shields import calibrate, paper
from shields.scenario import run_paper_scenario, scenario_features
from soft_tube_gym.physics import NeoHookean, TubeGeometry, TubeParams, rk4_step
from soft_tube_gym.physics.params import (
    CALIBRATED_ETA_PA_S,
    CALIBRATED_MU_PA,
    CALIBRATION_RESIDUALS,
)

HEADER = "t,lam_t,lam_z,dlam_t,dlam_z,u_nom,u_safe,h"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = ("safe_set.png", "run.png", "trajectory.png")


def _run(out: Path, *extra: str) -> Path:
    assert paper.main(["--out", str(out), *extra]) == 0
    return out


@pytest.fixture(scope="module")
def correct_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("paper")
    return _run(folder / "x", "--json", str(folder / "paper.json"))


def test_the_json_record_names_its_command_and_commit_and_holds_the_summary(
    correct_dir: Path,
) -> None:
    """``--json`` writes the summary through ResultRecord (the command, the commit of the code
    that ran, then the summary and the default bounds), next to the run's own summary.json."""
    doc = json.loads((correct_dir.parent / "paper.json").read_text())
    assert list(doc)[:2] == ["command", "commit"]
    assert doc["command"].startswith("python -m shields.paper --out ")
    assert "--json" in doc["command"]
    summary = json.loads((correct_dir / "summary.json").read_text())
    assert {k: doc[k] for k in summary} == summary and len(doc["default_input_bounds_pa"]) == 2


@pytest.fixture(scope="module")
def paper_form_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _run(tmp_path_factory.mktemp("paper") / "p", "--form", "paper", "--no-sampled-data")


def _table(folder: Path) -> np.ndarray:
    return np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1)


def _params_from_json(folder: Path) -> tuple[TubeParams, dict]:
    rec = json.loads((folder / "params.json").read_text())
    params = TubeParams(
        geometry=TubeGeometry(rec["Ri"], rec["Ro"], rec["Z"]),
        material=NeoHookean(mu_pa=rec["mu"]),
        damping_pa_s=rec["eta"],
        density_kg_m3=rec["rho"],
    )
    return params, rec


def test_outputs_exist(correct_dir: Path) -> None:
    for name in ("trajectory.csv", "params.json", *FIGURES):
        assert (correct_dir / name).is_file(), name
    for name in FIGURES:
        data = (correct_dir / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 10_000, name
    assert not (correct_dir / "form_comparison.png").exists()


def test_params_json_holds_the_papers_values(correct_dir: Path) -> None:
    _, rec = _params_from_json(correct_dir)
    for key in ("mu", "eta", "rho", "W_safe", "alpha1", "alpha2", "dt", "Ri", "Ro", "Z", "form"):
        assert key in rec, key
    assert rec["form"] == "correct"
    assert (rec["mu"], rec["eta"]) == (CALIBRATED_MU_PA, CALIBRATED_ETA_PA_S)
    # paper (docs/model.md sections 1, 11) and datasheet (section 11)
    expect = {"rho": 1070.0, "W_safe": 7900.0, "alpha1": 2500.0, "alpha2": 2500.0, "dt": 1e-4}
    for key, value in expect.items():
        assert rec[key] == value, key
    assert rec["Ri"] == pytest.approx(10.21e-3)
    assert rec["Ro"] == pytest.approx(14.43e-3)
    assert rec["Z"] == pytest.approx(90e-3)


def test_csv_header_rows_and_time(correct_dir: Path) -> None:
    with open(correct_dir / "trajectory.csv") as fh:
        assert fh.readline().rstrip("\n") == HEADER
    table = _table(correct_dir)
    assert table.shape == (10_000, 8)
    np.testing.assert_allclose(table[:, 0], np.arange(10_000) * 1e-4, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(table[0, 1:5], [1.0, 1.0, 0.0, 0.0])
    # the paper's nominal pressure, docs/model.md section 11
    t = table[:, 0]
    u_nom = np.where(t < 0.5, 10_000.0 * np.sin(2 * math.pi * t), 0.0)
    np.testing.assert_allclose(table[:, 5], u_nom, rtol=1e-12, atol=1e-9)


def test_csv_obeys_the_reference_dynamics(correct_dir: Path) -> None:
    """Each row stepped with the NumPy RK4 under its recorded u_safe gives the next row."""
    params, rec = _params_from_json(correct_dir)
    table = _table(correct_dir)
    states, u_safe = table[:, 1:5], table[:, 6]
    nxt = rk4_step(params, states[:-1], u_safe[:-1], rec["dt"])
    np.testing.assert_allclose(nxt, states[1:], rtol=1e-12, atol=1e-12)


def test_csv_h_is_w_safe_minus_w_and_nonnegative(correct_dir: Path) -> None:
    params, rec = _params_from_json(correct_dir)
    table = _table(correct_dir)
    h = rec["W_safe"] - params.material.energy(table[:, 1], table[:, 2])
    np.testing.assert_allclose(table[:, 7], h, rtol=1e-12, atol=1e-9)
    assert table[:, 7].min() >= 0.0
    assert h.min() >= -1e-9


def test_csv_shows_what_the_paper_reports(correct_dir: Path) -> None:
    """The features of docs/model.md section 11, measured on the CSV alone (not through
    scenario_features)."""
    table = _table(correct_dir)
    t, lam, dlam, u_nom, u_safe = (
        table[:, 0],
        table[:, 1:3],
        table[:, 3:5],
        table[:, 5],
        table[:, 6],
    )
    active = u_safe != u_nom
    first, last = t[active][0], t[active][-1]
    # 1. follows the nominal pressure up to about 6 kPa, then drops sharply
    assert 5000.0 < u_safe.max() < 7000.0
    assert np.all(u_safe[t < first] == u_nom[t < first])
    k = int(np.argmax(active))
    assert u_safe[k + 20] < 0.5 * u_safe[k - 1]
    # 2. settles near 1.5 kPa while active
    late = u_safe[active][active.sum() // 2 :]
    assert abs(np.median(late) - 1500.0) < 300.0
    # 3. inactive again before 0.5 s
    assert 0.25 < last < 0.5
    # 4. lam_z decreases while active; circumferential states change ~10x more than axial
    assert lam[active][-1, 1] < lam[active][0, 1]
    assert np.ptp(lam[:, 0]) > 3 * np.ptp(lam[:, 1])
    assert np.ptp(dlam[:, 0]) > 5 * np.ptp(dlam[:, 1])
    # 5. returning to rest, still settling at the end
    dist = np.linalg.norm(lam - 1.0, axis=1)
    assert 1e-3 < dist[-1] < dist[t.searchsorted(0.5)]
    assert np.all(np.diff(dist[t > 0.7]) < 0)


def test_scenario_features_all_hold_for_the_defaults() -> None:
    feats = scenario_features(run_paper_scenario())
    assert all(feats.checks.values()), feats.checks
    assert len(feats.checks) == 6


def test_paper_form_leaves_the_safe_set(paper_form_dir: Path) -> None:
    table = _table(paper_form_dir)
    assert table.shape == (10_000, 8)
    assert table[:, 7].min() < 0.0
    params, rec = _params_from_json(paper_form_dir)
    assert rec["form"] == "paper"
    h = rec["W_safe"] - params.material.energy(table[:, 1], table[:, 2])
    np.testing.assert_allclose(table[:, 7], h, rtol=1e-12, atol=1e-9)
    nxt = rk4_step(params, table[:-1, 1:5], table[:-1, 6], rec["dt"])
    np.testing.assert_allclose(nxt, table[1:, 1:5], rtol=1e-12, atol=1e-12)
    for name in (*FIGURES, "form_comparison.png"):
        assert (paper_form_dir / name).read_bytes()[:8] == PNG_MAGIC, name


def test_form_paper_keeps_the_sampled_data_check_unless_told(tmp_path: Path) -> None:
    """``--form`` and ``--no-sampled-data`` are independent, as in MaterialSafetyShield: the
    paper's form with the check stays safe, and the summary says which checks ran."""
    folder = _run(tmp_path / "pc", "--form", "paper")
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["form"] == "paper" and summary["sampled_data_check"] is True
    assert summary["h_min_j_m3"] >= 0.0 and summary["sampled_data_corrections"] > 0
    rec = json.loads((folder / "params.json").read_text())
    assert rec["sampled_data"] is True


def test_paper_results_pinned_at_their_readme_values() -> None:
    """The README's numbers of the paper's scenario, with tolerances at their printed digits."""
    from shields.dip import min_h
    from shields.qp import Status

    assert min_h(1e-4, "paper", False) == pytest.approx(-57.0, abs=0.05)
    assert min_h(1e-4, "correct", False) == pytest.approx(-0.471, abs=5e-4)
    run = run_paper_scenario()
    assert float(run.h.min()) == pytest.approx(0.00034, abs=5e-6)
    assert int(np.count_nonzero(run.status & Status.SAMPLED_CORRECTED)) == 35
    feats = scenario_features(run)
    assert feats.peak_safe_pressure_pa == pytest.approx(6000.0, abs=5.0)
    assert feats.plateau_pressure_pa == pytest.approx(1490.0, abs=5.0)
    assert feats.first_active_s == pytest.approx(0.103, abs=5e-4)
    assert feats.last_active_s == pytest.approx(0.476, abs=5e-4)


def _snapshot(folder: Path) -> dict[str, tuple[int, str]]:
    return {
        p.name: (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
        for p in sorted(folder.iterdir())
    }


def test_second_run_without_force_refuses_and_keeps_files(
    correct_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = _snapshot(correct_dir)
    assert paper.main(["--out", str(correct_dir)]) == 2
    assert "--force" in capsys.readouterr().err
    assert paper.main(["--out", str(correct_dir), "--form", "paper"]) == 2
    assert _snapshot(correct_dir) == before


def test_existing_single_output_is_enough_to_refuse(tmp_path: Path) -> None:
    (tmp_path / "run.png").write_bytes(b"mine")
    assert paper.main(["--out", str(tmp_path)]) == 2
    assert (tmp_path / "run.png").read_bytes() == b"mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.png"]


def test_calibration_residuals_are_the_recorded_ones() -> None:
    res = calibrate.residuals(CALIBRATED_MU_PA, CALIBRATED_ETA_PA_S)
    assert set(res) == set(CALIBRATION_RESIDUALS)
    for key, value in res.items():
        assert value == pytest.approx(CALIBRATION_RESIDUALS[key], abs=1e-6), key
        assert abs(value) < 0.1, key
    # and they are the stated features of the run
    f = scenario_features(run_paper_scenario())
    assert res["peak"] == pytest.approx((f.peak_safe_pressure_pa - 6000.0) / 6000.0)
    assert res["plateau"] == pytest.approx((f.plateau_pressure_pa - 1500.0) / 1500.0)


def test_force_leaves_no_stale_figure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--force after a --form paper run: the paper-form figure is not left behind, and the
    summary lists only what this run wrote."""
    folder = _run(tmp_path / "f", "--form", "paper")
    assert (folder / "form_comparison.png").exists()
    capsys.readouterr()
    _run(folder, "--force")
    assert not (folder / "form_comparison.png").exists()
    assert "form_comparison.png" not in capsys.readouterr().out


def test_calibration_is_written_as_data_never_source(tmp_path: Path) -> None:
    """``--write`` used to rewrite params.py by regex (in site-packages on a normal install);
    it writes the JSON file the package reads, and the package's constants come from it."""
    from soft_tube_gym.physics import params

    assert calibrate.CALIBRATION_FILE == params.CALIBRATION_FILE
    assert params.CALIBRATION_FILE.suffix == ".json" and params.CALIBRATION_FILE.is_file()
    # the constants and the default tube carry the file's values (read here with json, not
    # with load_calibration, which defines the constants)
    raw = json.loads(params.CALIBRATION_FILE.read_text())
    assert (CALIBRATED_MU_PA, CALIBRATED_ETA_PA_S) == (raw["mu_pa"], raw["eta_pa_s"])
    assert CALIBRATION_RESIDUALS == raw["residuals"] and set(raw["residuals"]) == {
        "peak", "plateau", "order_of_magnitude"
    }  # fmt: skip
    tube = TubeParams()
    assert tube.material.mu_pa == raw["mu_pa"] and tube.damping_pa_s == raw["eta_pa_s"]
    source_before = Path(params.__file__).read_text()
    result = {"mu_pa": 1.0e4, "eta_pa_s": 5.0e3, "residuals": {"peak": 0.1234567}}
    target = tmp_path / "calibration.json"
    calibrate.write_calibration(result, target)
    assert params.load_calibration(target) == (1.0e4, 5.0e3, {"peak": 0.123457})
    assert Path(params.__file__).read_text() == source_before
    target.write_text("{")
    with pytest.raises(ValueError, match="malformed"):
        params.load_calibration(target)
