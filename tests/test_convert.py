"""The converters from measured ocean records to force CSVs (dobnet_trl/convert.py) and the shipped records."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from dobnet_trl import convert as cv
from dobnet_trl.envs.disturbances import DATA_DIR, read_force_csv

torch.set_num_threads(1)
G = cv.GRAVITY
U_MAX = np.array([120.0, 120.0, 120.0])


@pytest.fixture(scope="module")
def vehicle() -> cv.Vehicle:
    return cv.load_vehicle()


# ------------------------------------------------------------------------------------------------ dispersion


def test_dispersion_satisfies_relation_over_regimes():
    omega = np.linspace(0.05, 6.0, 200)
    for depth in (0.5, 8.0, 100.0):
        k = cv.solve_dispersion(omega, depth)
        np.testing.assert_allclose(G * k * np.tanh(k * depth), omega**2, rtol=1e-12)


def test_dispersion_deep_water_limit():
    omega = np.array([0.5, 1.0, 2.0, 4.0])
    k = cv.solve_dispersion(omega, depth=5000.0)
    np.testing.assert_allclose(k, omega**2 / G, rtol=1e-10)


def test_dispersion_shallow_water_limit():
    depth = 0.2
    omega = np.array([0.01, 0.02, 0.05])  # kh <= ~0.01: omega = k sqrt(g h) to O((kh)^2 / 6)
    k = cv.solve_dispersion(omega, depth)
    kh = k * depth
    assert np.all(kh < 0.02)
    np.testing.assert_allclose(omega / (k * math.sqrt(G * depth)), 1.0, atol=np.max(kh) ** 2 / 6 * 1.1 + 1e-12)
    # an intermediate case (T = 8 s, h = 8 m) against an independent bracketing root finder
    from scipy.optimize import brentq

    omega8 = 2 * math.pi / 8.0
    k_ref = brentq(lambda k: G * k * math.tanh(8.0 * k) - omega8**2, 1e-6, 10.0, xtol=1e-15)
    assert float(cv.solve_dispersion(omega8, 8.0)) == pytest.approx(k_ref, rel=1e-10)


# ------------------------------------------------------------------------------------------------ Airy kinematics


def test_regular_wave_airy_amplitudes_and_phase():
    a, period, depth, z = 0.9, 8.0, 8.0, -1.5
    omega = 2 * math.pi / period
    comps = cv.WaveComponents(np.array([1 / period]), np.array([a]), np.array([0.3]), np.array([0.0]))
    t = np.arange(0, 2 * period, 0.002)
    vel, acc = cv.wave_kinematics(comps, t, depth, z)
    k = float(cv.solve_dispersion(omega, depth))
    uh = a * omega * math.cosh(k * (z + depth)) / math.sinh(k * depth)
    w = a * omega * math.sinh(k * (z + depth)) / math.sinh(k * depth)
    assert np.abs(vel[:, 0]).max() == pytest.approx(uh, rel=1e-5)
    assert np.abs(vel[:, 1]).max() == pytest.approx(0.0, abs=1e-12)  # direction 0: all along x
    assert np.abs(vel[:, 2]).max() == pytest.approx(w, rel=1e-5)
    assert np.abs(acc[:, 0]).max() == pytest.approx(uh * omega, rel=1e-5)
    # the acceleration is the time derivative of the velocity (signs of the Airy sums)
    num = np.gradient(vel, t, axis=0)
    np.testing.assert_allclose(num[5:-5], acc[5:-5], atol=1e-4 * uh * omega)


def test_direction_splits_horizontal_velocity():
    comps = cv.WaveComponents(np.array([0.1]), np.array([1.0]), np.array([0.0]), np.array([math.radians(30)]))
    vel, _ = cv.wave_kinematics(comps, np.linspace(0, 10, 101), 8.0, -1.5)
    np.testing.assert_allclose(vel[:, 1], vel[:, 0] * math.tan(math.radians(30)), atol=1e-12)


def test_random_components_preserve_band_energy():
    freqs = np.array([0.05, 0.1, 0.15, 0.2])
    density = np.array([0.5, 2.0, 1.0, 0.0])
    comps = cv.random_components(freqs, density, np.random.default_rng(0), sub_per_band=7)
    m0_components = float(np.sum(comps.amplitude**2) / 2)
    assert m0_components == pytest.approx(float(np.sum(density * np.diff(cv.band_edges(freqs)))), rel=1e-12)
    assert comps.frequency.size == 3 * 7  # the empty band contributes nothing
    edges = cv.band_edges(freqs)
    assert edges[0] < comps.frequency.min() and comps.frequency.max() < edges[3]


# ------------------------------------------------------------------------------------------------ Morison force


def test_morison_closed_form_sinusoidal_velocity(vehicle):
    amp, omega = np.array([0.8, 0.5, 0.3]), 2 * math.pi / 6.0
    t = np.linspace(0, 12, 601)[:, None]
    u = amp * np.sin(omega * t)
    dudt = amp * omega * np.cos(omega * t)
    # independent numbers from conf/env/auv.yaml: rho V = m = 60 kg, M_A = (30, 30, 80) kg,
    # Dl = (15, 15, 40), Dq = 0.5 * 1025 * Cd * A = (102.5, 102.5, 393.6)
    ca = np.array([90.0, 90.0, 140.0])
    dl = np.array([15.0, 15.0, 40.0])
    dq = 0.5 * 1025.0 * np.array([1.0, 1.0, 1.2]) * np.array([0.2, 0.2, 0.64])
    expected = ca * dudt + dl * u + dq * np.abs(u) * u
    np.testing.assert_allclose(cv.morison_force(u, dudt, vehicle), expected, rtol=1e-12, atol=1e-9)


def test_turbulence_pipeline_filters_and_differentiates(vehicle):
    fs, f0 = 32.0, 0.2
    t = np.arange(0, 120, 1 / fs)
    slow = 0.2 * np.sin(2 * math.pi * f0 * t)
    vel = np.stack([-0.5 + slow + 0.05 * np.sin(2 * math.pi * 6.0 * t), 0 * t, 0 * t], axis=1)
    t_out, force, info = cv.turbulence_force(t, vel, vehicle, mean="velocity", trim_s=5.0)
    assert np.allclose(np.diff(t_out), 0.05) and t_out[0] == 0.0
    tt = t_out + 5.0
    u = 0.2 * np.sin(2 * math.pi * f0 * tt)
    expected = 90.0 * 0.2 * 2 * math.pi * f0 * np.cos(2 * math.pi * f0 * tt) + 15.0 * u + 102.5 * np.abs(u) * u
    # the 6-Hz ripple is gone (it alone would add 90 * 0.05 * 2 pi * 6 = 170 N) and the slow part is exact
    np.testing.assert_allclose(force[:, 0], expected, atol=0.5)
    assert info["mean_velocity_mps"][0] == pytest.approx(-0.5, abs=1e-3)


def test_crossfade_weights_are_power_complementary():
    t = np.linspace(0, 30, 3001)
    w = [cv.crossfade_weights(t, 10.0, 4.0, i, 3) for i in range(3)]
    np.testing.assert_allclose(sum(x[0] ** 2 for x in w), 1.0, atol=1e-12)
    for weight, dweight in w:  # analytic derivative matches the numerical one, with no jump at the fade ends
        np.testing.assert_allclose(np.gradient(weight, t)[2:-2], dweight[2:-2], atol=2e-3)
        assert np.abs(np.diff(dweight)).max() < 0.02  # smooth; a plain cos ramp jumps by pi / (2 fade) = 0.39


# ------------------------------------------------------------------------------------------------ NDBC reading

OLD_LAYOUT = """YY MM DD hh   .050   .100   .150   .200
96 01 01 00    .10   2.00   1.00    .20
96 01 01 01 999.00 999.00 999.00 999.00
96 01 01 02    .20   3.00   1.50    .30
96 01 01 03    .10   1.00   0.50    .10
"""
NEW_LAYOUT = """#YY  MM DD hh mm  .0500  .1000  .1500  .2000
2018 01 01 00 40   0.10   2.00   1.00   0.20
2018 01 01 01 40   0.20   3.00   1.50   0.30
"""


def test_ndbc_old_layout_drops_999_rows(tmp_path):
    path = tmp_path / "46042w1996.txt"
    path.write_text(OLD_LAYOUT)
    hours, dropped = cv.read_ndbc_spectra(path)
    assert dropped == 1 and len(hours) == 3
    assert [h.stamp for h in hours] == ["1996-01-01 00:00", "1996-01-01 02:00", "1996-01-01 03:00"]
    assert [h.line for h in hours] == [2, 4, 5]
    np.testing.assert_allclose(hours[1].density, [0.2, 3.0, 1.5, 0.3])
    assert hours[0].hs == pytest.approx(4 * math.sqrt(0.05 * 3.3))
    assert hours[0].tp == pytest.approx(10.0)


def test_ndbc_new_layout_with_minutes(tmp_path):
    path = tmp_path / "data.txt"
    path.write_text(NEW_LAYOUT)
    hours, dropped = cv.read_ndbc_spectra(path)
    assert dropped == 0 and [h.stamp for h in hours] == ["2018-01-01 00:40", "2018-01-01 01:40"]
    np.testing.assert_allclose(hours[0].freqs, [0.05, 0.1, 0.15, 0.2])


def test_ndbc_bad_row_is_named(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text(OLD_LAYOUT + "96 01 01 04    .10   1.00\n")
    with pytest.raises(cv.ConvertError, match=r"bad\.txt, row 6"):
        cv.read_ndbc_spectra(path)


def test_shared_ndbc_files_if_present():
    real = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "46042w1996.txt"
    if not real.is_file():
        pytest.skip("shared/data/real not present")
    hours, dropped = cv.read_ndbc_spectra(real)
    assert dropped == 112 and len(hours) == 8600  # the README of shared/data/real: 8712 rows, 112 all-999


# ------------------------------------------------------------------------------------------------ command line


def run_cli(*argv: str) -> int:
    return cv.main([str(a) for a in argv])


def test_help_for_every_subcommand(capsys):
    for sub in ("waves", "turbulence", "record", "stats"):
        with pytest.raises(SystemExit) as exc:
            cv.main([sub, "--help"])
        assert exc.value.code == 0
        assert "--" in capsys.readouterr().out


def write_user_record(path: Path, rows: list[str]) -> None:
    path.write_text("t_ms,Fx,Fy,other\n" + "\n".join(rows) + "\n")


def test_record_cli_roundtrip_and_no_overwrite(tmp_path, capsys):
    src = tmp_path / "mine.csv"
    rows = [f"{i * 50},{10 * math.sin(i / 10):.6f},{-i:.1f},7" for i in range(400)]
    write_user_record(src, rows)
    out = tmp_path / "mine_force.csv"
    args = ["record", "--in", src, "--time-col", "t_ms", "--time-scale", "0.001", "--fx-col", "Fx", "--fy-col", "Fy",
            "--out", out]
    assert run_cli(*args) == 0
    time, force = read_force_csv(out)
    assert time.shape == (400,) and float(time[-1]) == pytest.approx(19.95)
    assert float(force[10, 0]) == pytest.approx(10 * math.sin(1.0), abs=1e-4)
    assert float(force[399, 1]) == pytest.approx(-399.0) and float(force[:, 2].abs().max()) == 0.0
    capsys.readouterr()
    before = out.read_bytes()
    assert run_cli(*args, "--scale", "2") == 2  # exists, no --force
    assert "--force" in capsys.readouterr().err and out.read_bytes() == before
    assert run_cli(*args, "--scale", "2", "--force") == 0
    assert float(read_force_csv(out)[1][399, 1]) == pytest.approx(-798.0)


def test_record_cli_short_and_coarse_records_get_their_statistics(tmp_path, capsys):
    """A 2-row, 20-s record once wrote its CSV and then crashed in peak_summary (issue 30, item 9): the window
    statistics are now taken on the episodes' 0.05-s grid, and a record shorter than one window has none."""
    import json

    for rows, windows in ((["0,100,0,0", "20000,100,0,0"], 2), (["0,100,0,0", "5000,100,0,0"], 0)):
        src, out = tmp_path / f"short{windows}.csv", tmp_path / f"short{windows}_force.csv"
        write_user_record(src, rows)
        capsys.readouterr()
        assert run_cli("record", "--in", src, "--time-col", "t_ms", "--time-scale", "0.001", "--fx-col", "Fx",
                       "--out", out) == 0
        stats = json.loads(capsys.readouterr().out)["stats"]
        assert out.is_file() and stats["windows"] == windows
        if windows:
            assert stats["peak_over_umax"]["max"] == pytest.approx(100 / 120, abs=1e-3)  # u_max 120 N
        else:
            assert stats["peak_over_umax"] is None and "shorter than one" in stats["note"]


def test_record_cli_acceleration_uses_vehicle_inertia(tmp_path):
    src = tmp_path / "imu.csv"
    src.write_text("time,ax,ay,az\n" + "\n".join(f"{i * 0.1:.1f},1,2,-1" for i in range(200)) + "\n")
    out = tmp_path / "imu_force.csv"
    assert run_cli("record", "--in", src, "--time-col", "time", "--fx-col", "ax", "--fy-col", "ay", "--fz-col", "az",
                   "--quantity", "acceleration", "--dt", "0.05", "--out", out) == 0
    time, force = read_force_csv(out)
    assert float(time[1] - time[0]) == pytest.approx(0.05)
    np.testing.assert_allclose(force[0].numpy(), [90.0, 180.0, -140.0])


@pytest.mark.parametrize(
    "rows, pattern",
    [
        (["0,1,2,0", "50,1,2,0", "100,nan,2,0", "150,1,2,0"], r"mine\.csv, row 4: NaN"),
        (["0,1,2,0", "50,1,2,0", "50,1,2,0", "150,1,2,0"], r"mine\.csv, row 4: time"),
        (["0,1,2,0", "50,1,2,0", "100,x,2,0"], r"mine\.csv, row 4: cannot read"),
    ],
)
def test_record_cli_bad_rows_are_named(tmp_path, capsys, rows, pattern):
    src = tmp_path / "mine.csv"
    write_user_record(src, rows)
    out = tmp_path / "out.csv"
    assert run_cli("record", "--in", src, "--time-col", "t_ms", "--fx-col", "Fx", "--out", out) == 2
    assert re.search(pattern, capsys.readouterr().err)
    assert not out.exists()


def test_record_cli_missing_column_and_file(tmp_path, capsys):
    src = tmp_path / "mine.csv"
    write_user_record(src, ["0,1,2,0", "50,1,2,0"])
    assert run_cli("record", "--in", src, "--time-col", "t_ms", "--fx-col", "Fz_typo", "--out", tmp_path / "o.csv") == 2
    err = capsys.readouterr().err
    assert "mine.csv" in err and "Fz_typo" in err
    assert run_cli("record", "--in", tmp_path / "nope.csv", "--time-col", "t", "--fx-col", "F", "--out", tmp_path / "o.csv") == 2
    assert "nope.csv: file not found" in capsys.readouterr().err


def test_waves_cli_on_small_spectrum_file(tmp_path, capsys):
    spec = tmp_path / "tiny.txt"
    spec.write_text(OLD_LAYOUT.replace(".10   2.00   1.00    .20", ".10   9.00   4.00    .20"))
    out = tmp_path / "w.csv"
    args = ["waves", "--in", spec, "--hours", "2", "--segment", "20", "--fade", "4", "--eval-duration", "20",
            "--target", "0.01,100", "--out", out]
    assert run_cli(*args) == 0
    time, force = read_force_csv(out)
    assert float(time[-1]) == pytest.approx(40.0) and torch.isfinite(force).all()
    assert float(force.abs().max()) > 1.0
    capsys.readouterr()
    assert run_cli(*args) == 2 and "already exists" in capsys.readouterr().err
    # reproducible: the same seed gives the same record
    assert run_cli(*args, "--force") == 0 and torch.equal(read_force_csv(out)[1], force)


def test_turbulence_cli_missing_column(tmp_path, capsys):
    src = tmp_path / "adv.csv"
    src.write_text("time_s,u_mps,v_mps\n0,1,2\n0.03125,1,2\n")
    assert run_cli("turbulence", "--in", src, "--out", tmp_path / "t.csv") == 2
    assert "w_mps" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ shipped records

# The statistics documented in dobnet_trl/data/README.md (non-overlapping 10-s windows, peak = max_i |d_i|/u_max_i).
SHIPPED = {
    "waves.csv": {"duration": 2400.0, "rms": [40.50, 40.97, 79.28], "q25": 0.889, "q50": 1.153, "q75": 1.680},
    "turbulence.csv": {"duration": 1292.0, "rms": [10.06, 15.79, 5.07], "q25": 0.248, "q50": 0.284, "q75": 0.322},
}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_record_has_documented_statistics(name):
    path = DATA_DIR / name
    assert path.is_file(), f"{path} missing: regenerate with the commands in dobnet_trl/data/README.md"
    assert path.stat().st_size < 3_000_000
    time, force = read_force_csv(path)
    t, f = time.numpy(), force.numpy()
    doc = SHIPPED[name]
    assert t[-1] - t[0] == pytest.approx(doc["duration"]) and np.allclose(np.diff(t), 0.05)
    stats = cv.record_stats(t, f, U_MAX)
    np.testing.assert_allclose(stats["rms_N"], doc["rms"], rtol=0.01)
    np.testing.assert_allclose(np.abs(stats["mean_N"]), 0.0, atol=1.0)
    for q in ("q25", "q50", "q75"):
        assert stats["peak_over_umax"][q] == pytest.approx(doc[q], rel=0.01)
    assert (DATA_DIR / "README.md").is_file()


def test_collected_sum_statistics_and_envs():
    from dobnet_trl.envs import make_env

    waves = read_force_csv(DATA_DIR / "waves.csv")[1].numpy()
    turb = read_force_csv(DATA_DIR / "turbulence.csv")[1].numpy()
    stats = cv.summed_window_stats([waves, turb], U_MAX, windows=2000, seed=0)
    assert 1.0 <= stats["peak_over_umax"]["q50"] <= 1.4  # documented: median 1.17 (5000 windows)
    for dist in ("collected", "wave_spectrum", "turbulence"):
        env = make_env(num_envs=16, disturbance=dist, seed=0, history=False)
        td = env.rollout(200)
        assert td.batch_size == torch.Size([16, 200])
        d = td["next", "disturbance"]
        assert torch.isfinite(d).all() and float(d.abs().max()) > 10.0
