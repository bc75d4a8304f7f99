"""Disturbance sources: sinusoid peak bounds, per-env independence, CSV validation and recorded replay."""

from __future__ import annotations

import math

import pytest
import torch

from dobnet_trl.envs.disturbances import (
    DisturbanceDataError,
    EpisodeGrid,
    RecordedDisturbance,
    SinusoidDisturbance,
    SummedDisturbance,
    _sum_of_sines,
    make_disturbance,
    read_force_csv,
)

GRID = EpisodeGrid(dt=0.05, substeps=1, max_steps=200)  # table spacing 25 ms, 401 points, 10 s
U_MAX = torch.tensor([120.0, 120.0, 120.0])


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize("scenario,low,high", [("small", 1.0, 1.2), ("large", 1.3, 1.5)])
def test_sinusoid_realised_peak_per_axis(make_cfg, scenario, low, high):
    cfg = make_cfg(f"disturbance={scenario}")
    source = make_disturbance(cfg.disturbance, GRID, U_MAX)
    table = source.sample(1024, _gen(1), "cpu", torch.float32)
    assert table.shape == (1024, GRID.num_points, 3)
    ratio = table.abs().amax(1) / U_MAX  # realised peak per env and axis, over the episode table
    assert ratio.min() >= low - 1e-5 and ratio.max() <= high + 1e-5
    # kappa really spreads over the range (not a constant), on every axis
    assert (ratio.amin(0) < low + 0.02).all() and (ratio.amax(0) > high - 0.02).all()
    # every episode truly exceeds the thrusters on every axis
    assert (ratio >= 1.0 - 1e-5).all()


def test_sinusoid_parameters_and_continuous_peak(make_cfg):
    cfg = make_cfg("disturbance=large")
    source = make_disturbance(cfg.disturbance, GRID, U_MAX)
    par = source.draw_parameters(256, _gen(2), "cpu", torch.float64)
    table = source.sample(256, _gen(2), "cpu", torch.float64)  # same generator state -> same episode
    assert par["period"].min() >= 3.0 and par["period"].max() <= 10.0
    assert par["amplitude"].shape == (256, 3, 3)
    # the table is the sum of sines of these parameters, and its peak is the reported peak ratio
    t = GRID.times(dtype=torch.float64)
    again = _sum_of_sines(par["amplitude"], par["period"], par["phase"], t).transpose(-1, -2)
    assert torch.allclose(again, table, atol=1e-9)
    assert torch.allclose(table.abs().amax(1) / U_MAX.double(), par["peak_ratio"], atol=1e-9)
    # between the 25 ms samples the continuous signal rises only marginally above the sampled peak
    fine = _sum_of_sines(par["amplitude"], par["period"], par["phase"], torch.arange(10001, dtype=torch.float64) * 1e-3)
    cont = fine.abs().amax(-1) / 120.0
    assert (cont >= par["peak_ratio"] - 1e-12).all() and (cont <= par["peak_ratio"] * (1 + 1e-3)).all()


def test_sinusoid_fine_peak_grid_bounds_both(make_cfg):
    cfg = make_cfg("disturbance=small")
    cfg.disturbance.peak_grid_dt = 0.005
    source = make_disturbance(cfg.disturbance, GRID, U_MAX)
    par = source.draw_parameters(512, _gen(3), "cpu", torch.float64)
    table = source.sample(512, _gen(3), "cpu", torch.float64)
    sampled = table.abs().amax(1) / 120.0
    fine = _sum_of_sines(par["amplitude"], par["period"], par["phase"], torch.arange(2001, dtype=torch.float64) * 0.005)
    fine_peak = fine.abs().amax(-1) / 120.0
    for peak in (sampled, fine_peak):
        assert peak.min() >= 1.0 - 1e-9 and peak.max() <= 1.2 + 1e-9
    with pytest.raises(ValueError, match="peak_grid_dt"):
        SinusoidDisturbance(GRID, U_MAX, peak_grid_dt=0.5)


def test_each_env_and_episode_draws_its_own_disturbance(make_base_env):
    env = make_base_env(16, "disturbance=large", seed=4)
    env.reset()
    table = env.episode_realisation()["disturbance_table"]
    flat = table.reshape(16, -1)
    distance = torch.cdist(flat, flat) + torch.eye(16) * 1e9
    assert distance.min() > 1.0  # no two envs share a realisation
    assert (table[:, :, 0] - table[:, :, 1]).abs().amax(1).min() > 1.0  # nor do the axes of one env
    env.reset()
    assert (env.episode_realisation()["disturbance_table"] - table).abs().amax((1, 2)).min() > 1.0


def test_sinusoid_range_validation():
    with pytest.raises(ValueError, match="peak_ratio_range"):
        SinusoidDisturbance(GRID, U_MAX, peak_ratio_range=(1.5, 1.3))
    with pytest.raises(ValueError, match="num_components"):
        SinusoidDisturbance(GRID, U_MAX, num_components=0)
    with pytest.raises(ValueError, match="unknown disturbance.kind"):
        make_disturbance({"kind": "tsunami"}, GRID, U_MAX)


# ------------------------------------------------------------------------------------------------ CSV records


def _write(path, rows, header="time_s,fx_N,fy_N,fz_N"):
    path.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return path


def _linear_rows(duration=12.0, step=0.1):
    n = int(round(duration / step)) + 1
    return [(i * step, 2.0 * i * step + 1.0, -3.0 * i * step, 5.0) for i in range(n)]


def test_csv_missing_file(tmp_path):
    missing = tmp_path / "nope.csv"
    with pytest.raises(DisturbanceDataError, match="nope.csv.*not found"):
        read_force_csv(missing)


def test_csv_missing_column(tmp_path):
    f = _write(tmp_path / "cols.csv", [(0, 1, 2)], header="time_s,fx_N,fy_N")
    with pytest.raises(DisturbanceDataError) as err:
        read_force_csv(f)
    assert "cols.csv" in str(err.value) and "fz_N" in str(err.value)


def test_csv_non_monotonic_time_names_the_row(tmp_path):
    rows = _linear_rows()
    rows[5] = (rows[3][0], *rows[5][1:])  # line 7 (header = line 1) goes back in time
    f = _write(tmp_path / "time.csv", rows)
    with pytest.raises(DisturbanceDataError) as err:
        read_force_csv(f)
    assert "time.csv" in str(err.value) and "row 7" in str(err.value) and "monoton" in str(err.value)


def test_csv_nan_names_the_row(tmp_path):
    rows = _linear_rows()
    rows[10] = (rows[10][0], rows[10][1], float("nan"), rows[10][3])
    f = _write(tmp_path / "nan.csv", rows)
    with pytest.raises(DisturbanceDataError) as err:
        read_force_csv(f)
    assert "nan.csv" in str(err.value) and "row 12" in str(err.value) and "NaN" in str(err.value)


def test_csv_unreadable_number_names_the_row(tmp_path):
    f = tmp_path / "text.csv"
    f.write_text("time_s,fx_N,fy_N,fz_N\n0,1,2,3\n0.1,one,2,3\n")
    with pytest.raises(DisturbanceDataError, match=r"text.csv, row 3"):
        read_force_csv(f)


def test_csv_shorter_than_an_episode(tmp_path):
    f = _write(tmp_path / "short.csv", _linear_rows(duration=9.0))
    read_force_csv(f)  # a valid record...
    with pytest.raises(DisturbanceDataError) as err:  # ...but too short for a 10 s episode
        RecordedDisturbance(GRID, U_MAX, f)
    msg = str(err.value)
    assert "short.csv" in msg and "shorter than one episode" in msg and "row 92" in msg  # 91 data rows + header


def test_recorded_needs_a_path():
    with pytest.raises(ValueError, match="disturbance.path"):
        make_disturbance({"kind": "recorded", "path": "???"}, GRID, U_MAX)


def test_recorded_replay_linear_interpolation_by_hand(tmp_path):
    # Irregular samples; on the 25 ms grid the interpolation is checked by hand at a few points.
    rows = [(0.0, 0.0, 0.0, 0.0), (0.1, 10.0, 1.0, 0.0), (0.3, -10.0, 2.0, 0.0), (0.35, 0.0, 4.0, 0.0), (20.0, 0.0, 4.0, 0.0)]
    source = RecordedDisturbance(GRID, U_MAX, _write(tmp_path / "hand.csv", rows))
    u = source.uniform
    assert u[1].tolist() == pytest.approx([2.5, 0.25, 0.0])  # t = 0.025: a quarter of the way to row 2
    assert u[2].tolist() == pytest.approx([5.0, 0.5, 0.0])  # t = 0.05
    assert u[8].tolist() == pytest.approx([0.0, 1.5, 0.0])  # t = 0.2: half-way between 10 and -10
    assert u[11].tolist() == pytest.approx([-7.5, 1.875, 0.0])  # t = 0.275: 7/8 of the second segment
    assert u[13].tolist() == pytest.approx([-5.0, 3.0, 0.0])  # t = 0.325: half-way into the third segment
    assert u.shape[0] == 801  # 20 s at 25 ms


def test_recorded_replay_reproduces_the_record_from_seeded_offsets(tmp_path):
    source = RecordedDisturbance(GRID, U_MAX, _write(tmp_path / "lin.csv", _linear_rows(duration=30.0, step=0.1)))
    table = source.sample(64, _gen(5), "cpu", torch.float64)
    # fx = 2 t + 1 exactly -> each row's start time gives its offset, a whole number of grid steps
    start = (table[:, 0, 0] - 1.0) / 2.0
    offset = start / GRID.spacing
    assert torch.allclose(offset, offset.round(), atol=1e-6)
    t = start[:, None] + GRID.times(dtype=torch.float64)
    assert torch.allclose(table[..., 0], 2 * t + 1, atol=1e-9)
    assert torch.allclose(table[..., 1], -3 * t, atol=1e-9)
    assert torch.allclose(table[..., 2], torch.full_like(t, 5.0))
    assert offset.unique().numel() > 32  # envs start at different offsets
    assert offset.min() >= 0 and offset.max() <= source.num_offsets - 1
    # seeded: the same seed gives the same offsets, another seed others
    assert torch.equal(source.sample(64, _gen(5), "cpu", torch.float64), table)
    assert not torch.equal(source.sample(64, _gen(6), "cpu", torch.float64), table)


def test_recorded_scale_and_mean_removal(tmp_path):
    f = _write(tmp_path / "lin.csv", _linear_rows(duration=12.0))
    plain = RecordedDisturbance(GRID, U_MAX, f)
    scaled = RecordedDisturbance(GRID, U_MAX, f, scale=2.0, remove_mean=True)
    time, force = read_force_csv(f)
    assert torch.allclose(scaled.uniform, 2.0 * (plain.uniform - force.mean(0)), atol=1e-9)


def test_collected_is_the_sum_of_its_sources(tmp_path):
    a = _write(tmp_path / "a.csv", _linear_rows(duration=15.0))
    b = _write(tmp_path / "b.csv", [(r[0], 1.0, 1.0, 1.0) for r in _linear_rows(duration=15.0)])
    cfg = {"kind": "collected", "sources": [{"path": str(a)}, {"path": str(b), "scale": 3.0}]}
    source = make_disturbance(cfg, GRID, U_MAX)
    assert isinstance(source, SummedDisturbance)
    table = source.sample(8, _gen(7), "cpu", torch.float64)
    start = (table[:, 0, 0] - 1.0 - 3.0) / 2.0  # fx = (2 t + 1) + 3
    t = start[:, None] + GRID.times(dtype=torch.float64)
    assert torch.allclose(table[..., 0], 2 * t + 4, atol=1e-9)
    assert torch.allclose(table[..., 2], torch.full_like(t, 8.0))


def test_recorded_env_end_to_end(tmp_path, make_cfg):
    from dobnet_trl.envs import AUVEnv

    f = _write(tmp_path / "env.csv", _linear_rows(duration=20.0, step=0.05))
    cfg = make_cfg("disturbance=recorded", f"disturbance.path={f}")
    env = AUVEnv(cfg.env, cfg.disturbance, num_envs=4, seed=0)
    td = env.reset()
    td.set("action", torch.zeros(4, 3))
    out = env.step(td)["next"]
    table = env.episode_realisation()["disturbance_table"]
    # the step's disturbance is the Simpson average of d over the period: for linear d, its mid-point value
    assert torch.allclose(out["disturbance"], table[:, 1].float(), atol=1e-4)
    assert math.isfinite(out["reward"].sum().item())
