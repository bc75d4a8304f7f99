"""Inputs that used to get through: odd files, absurd records and values, and the converter's outputs."""

from __future__ import annotations

import errno
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from dobnet_trl import convert as cv
from dobnet_trl.records import user_record
from dobnet_trl.envs import disturbances as dist
from dobnet_trl.envs.disturbances import DisturbanceDataError, EpisodeGrid, RecordedDisturbance, read_force_csv

GRID = EpisodeGrid(dt=0.05, substeps=1, max_steps=200)
U_MAX = torch.tensor([120.0, 120.0, 120.0])
HEADER = "time_s,fx_N,fy_N,fz_N\n"


def _record(path: Path, duration: float = 12.0, value: float = 1.0, step: float = 0.05) -> Path:
    rows = [f"{i * step:.4f},{value},{-value},0" for i in range(int(round(duration / step)) + 1)]
    path.write_text(HEADER + "\n".join(rows) + "\n")
    return path


def _user_record(path: Path) -> Path:
    path.write_text("t,F\n" + "\n".join(f"{i * 0.05:.2f},{math.sin(i / 10):.4f}" for i in range(300)) + "\n")
    return path


# ------------------------------------------------------------------------------------------------ text encodings
def test_bom_prefixed_csv_is_read(tmp_path):
    plain = _record(tmp_path / "plain.csv")
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    utf16 = tmp_path / "utf16.csv"
    utf16.write_text(plain.read_text(), encoding="utf-16")  # with its BOM, as spreadsheets export "Unicode text"
    for f in (bom, utf16):
        t, force = read_force_csv(f)
        assert torch.equal(force, read_force_csv(plain)[1])
    src = tmp_path / "mine.csv"
    src.write_bytes(b"\xef\xbb\xbf" + _user_record(tmp_path / "m.csv").read_bytes())
    assert cv.main(["record", "--in", str(src), "--time-col", "t", "--fx-col", "F", "--out", str(tmp_path / "o.csv")]) == 0


@pytest.mark.parametrize("content", [b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", b"time_s,fx_N\n\xff\xfe\xfa,1\n"])
def test_binary_input_is_a_clear_error(tmp_path, capsys, content):
    f = tmp_path / "image.csv"
    f.write_bytes(content)
    with pytest.raises(DisturbanceDataError, match=r"image\.csv: is (a binary file|not UTF-8)"):
        read_force_csv(f)
    assert cv.main(["record", "--in", str(f), "--time-col", "t", "--fx-col", "F", "--out", str(tmp_path / "o.csv")]) == 2
    assert "image.csv: is" in capsys.readouterr().err
    spec = tmp_path / "spec.txt"
    spec.write_bytes(content)
    with pytest.raises(cv.ConvertError, match="spec.txt: is"):
        cv.read_ndbc_spectra(spec)


# ------------------------------------------------------------------------------------------------ recorded bounds
def test_record_force_beyond_the_bound_is_refused_with_its_time(tmp_path):
    f = _record(tmp_path / "huge.csv", value=1e30)
    with pytest.raises(DisturbanceDataError, match=r"huge\.csv: force .* at time_s 0 .*exceeds 100 x u_max"):
        RecordedDisturbance(GRID, U_MAX, f)
    ok = _record(tmp_path / "ok.csv", value=1000.0)
    RecordedDisturbance(GRID, U_MAX, ok)  # 8 x u_max: a hard record, not a unit mistake
    with pytest.raises(DisturbanceDataError, match="disturbance.scale=100"):
        RecordedDisturbance(GRID, U_MAX, ok, scale=100.0)


def test_record_resampled_length_is_bounded(tmp_path, monkeypatch):
    monkeypatch.setattr(dist, "MAX_RECORD_POINTS", 1000)
    with pytest.raises(DisturbanceDataError, match=r"spans 30 s .*1,201 samples"):
        RecordedDisturbance(GRID, U_MAX, _record(tmp_path / "long.csv", duration=30.0))
    monkeypatch.undo()
    tiny = tmp_path / "tiny.csv"  # 46 bytes spanning 1e9 s: 8e10 samples, 320 GB as float32 x 3 ... refused at once
    tiny.write_text(HEADER + "0,1,1,1\n1e9,1,1,1\n")
    with pytest.raises(DisturbanceDataError, match="check that time_s is in seconds"):
        RecordedDisturbance(GRID, U_MAX, tiny)


def test_convert_resampled_length_is_bounded(tmp_path, capsys):
    src = tmp_path / "ms.csv"
    src.write_text("t,F\n0,1\n1e9,2\n")
    assert cv.main(["record", "--in", str(src), "--time-col", "t", "--fx-col", "F", "--dt", "0.05",
                    "--out", str(tmp_path / "o.csv")]) == 2
    assert "--time-scale" in capsys.readouterr().err and not (tmp_path / "o.csv").exists()


# ------------------------------------------------------------------------------------------------ NDBC spectra
SPEC = "#YY  MM DD hh mm  .0500  .1000  .1500  .2000\n2018 01 01 00 40   0.10   2.00   1.00   0.20\n"


def test_ndbc_zero_hz_band_is_refused(tmp_path):
    f = tmp_path / "zero.txt"
    f.write_text(SPEC.replace(".0500", "0.000"))
    with pytest.raises(cv.ConvertError, match=r"zero\.txt, row 1: band frequency 0 Hz"):
        cv.read_ndbc_spectra(f)


@pytest.mark.parametrize("date, what", [("2018 13 01 00 40", "month"), ("2018 01 01 99 40", "hour"),
                                        ("2018 02 30 00 40", "day"), ("2018 01 01 00 75", "minute")])
def test_ndbc_impossible_dates_are_refused(tmp_path, date, what):
    f = tmp_path / "dates.txt"
    f.write_text(SPEC.replace("2018 01 01 00 40", date))
    with pytest.raises(cv.ConvertError, match=r"dates\.txt, row 2: date .* is not a valid UTC time"):
        cv.read_ndbc_spectra(f)


# ------------------------------------------------------------------------------------------------ ADV velocity
def _adv(n: int, gap_at: int | None = None, gap: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / 32.0
    if gap_at is not None:
        t[gap_at:] += gap
    v = np.stack([0.3 * np.sin(t), 0.1 * np.cos(2 * t), 0.05 * np.sin(3 * t)], axis=1)
    return t, v


@pytest.mark.parametrize("n", [2, 15, 16])
def test_adv_too_short_for_the_filter_is_a_clear_error(n):
    t, v = _adv(n)
    with pytest.raises(cv.ConvertError, match=rf"has {n} samples.*give at least"):
        cv.turbulence_force(t, v, cv.load_vehicle(), trim_s=0.0)


def test_adv_time_gaps_are_bridged_with_a_warning(capsys):
    t, v = _adv(32 * 60, gap_at=32 * 30, gap=1000.0)
    _, _, info = cv.turbulence_force(t, v, cv.load_vehicle())
    err = capsys.readouterr().err
    assert "warning" in err and "1 time gap" in err and "1000.03 s" in err and info["time_gaps_bridged"] == 1
    cv.turbulence_force(*_adv(32 * 60), cv.load_vehicle())
    assert "gap" not in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ convert outputs
def _record_args(tmp_path: Path, *extra: str) -> list[str]:
    return ["record", "--in", str(_user_record(tmp_path / "mine.csv")), "--time-col", "t", "--fx-col", "F",
            "--out", str(tmp_path / "out.csv"), *extra]


def test_convert_report_never_replaces_the_out_csv_or_an_input(tmp_path, capsys):
    out = tmp_path / "out.csv"
    assert cv.main(_record_args(tmp_path, "--report", str(out))) == 2
    assert "--report" in capsys.readouterr().err and not out.exists()
    assert cv.main(_record_args(tmp_path, "--report", str(tmp_path / "mine.csv"), "--force")) == 2
    assert (tmp_path / "mine.csv").read_text().startswith("t,F")


def test_convert_report_is_not_overwritten_without_force(tmp_path, capsys):
    report = tmp_path / "report.json"
    report.write_text("keep me")
    assert cv.main(_record_args(tmp_path, "--report", str(report))) == 2
    assert "--force" in capsys.readouterr().err
    assert report.read_text() == "keep me" and not (tmp_path / "out.csv").exists()  # refused before converting
    assert cv.main(_record_args(tmp_path, "--report", str(report), "--force")) == 0
    assert json.loads(report.read_text())["kind"] == "record"
    assert cv.main(["stats", str(tmp_path / "out.csv"), "--report", str(report)]) == 2  # stats too
    assert cv.main(["stats", str(tmp_path / "out.csv"), "--report", str(report), "--force"]) == 0


def test_convert_unwritable_out_folder_is_refused_before_converting(tmp_path, capsys, monkeypatch):
    import tempfile

    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(tempfile, "NamedTemporaryFile", denied)  # what a read-only folder does (we run as root)
    read = []
    monkeypatch.setattr(user_record, "read_columns", lambda *a, **k: read.append(a))  # where convert record reads
    assert cv.main(_record_args(tmp_path)) == 2
    assert "cannot write in folder" in capsys.readouterr().err and not read


def test_convert_write_error_leaves_no_temporary(tmp_path, capsys, monkeypatch):
    def full(fname, *args, **kwargs):
        Path(fname).write_text("half")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savetxt", full)
    assert cv.main(_record_args(tmp_path)) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.csv"]
