"""NDBC spectral wave density files -> sea states -> wave force records (`convert waves`)."""

from __future__ import annotations

import argparse
import datetime
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dobnet_trl.records.common import ConvertError, read_text
from dobnet_trl.records.output import check_output, record_stats, window_peaks, write_force_csv
from dobnet_trl.records.vehicle import Vehicle, load_vehicle, morison_force
from dobnet_trl.records.wave_theory import (WaveComponents, band_edges, depth_transfer, group_velocity,
                                            random_components, solve_dispersion, wave_kinematics)


@dataclass
class SpectrumHour:
    source: str  # file name
    line: int  # 1-based line in the file
    stamp: str  # "YYYY-MM-DD hh:mm" (UTC by NDBC convention)
    freqs: np.ndarray  # band centres [Hz]
    density: np.ndarray  # S(f) [m^2/Hz]

    @property
    def hs(self) -> float:
        """Hm0 = 4 sqrt(m0), m0 = sum S df over the band widths."""
        return 4.0 * math.sqrt(float(np.sum(self.density * np.diff(band_edges(self.freqs)))))

    @property
    def tp(self) -> float:
        return 1.0 / float(self.freqs[int(np.argmax(self.density))])


MISSING_VALUE = 999.0


def read_ndbc_spectra(path: str | Path) -> tuple[list[SpectrumHour], int]:
    """Read an NDBC spectral wave density file, either layout:

    - '#YY  MM DD hh mm  .0200 ...' (4-digit year, minute column), or
    - 'YY MM DD hh   .030 ...' (older: 2-digit year, no minute).
    Rows with any band at the missing code 999 are dropped (the 46042 file has whole rows of 999.00).
    Returns (hours, number of dropped rows)."""
    path = Path(path)
    if not path.is_file():
        raise ConvertError(f"spectrum file {path}: file not found")
    lines = read_text(path, "spectrum file").splitlines()
    header_index = next((i for i, line in enumerate(lines) if line.strip()), None)
    if header_index is None:
        raise ConvertError(f"spectrum file {path}: the file is empty")
    header = lines[header_index].lstrip("#").split()
    names = [h.upper() for h in header]
    date_cols = []
    for tok in names:
        if tok in ("YY", "YYYY", "MM", "DD", "HH", "MN", "MI"):
            date_cols.append(tok)
        else:
            break
    if len(date_cols) < 4 or date_cols[0] not in ("YY", "YYYY"):
        raise ConvertError(
            f"spectrum file {path}, row {header_index + 1}: header {header[:6]} is not an NDBC spectral density "
            "header (expected '#YY MM DD hh [mm] f1 f2 ...')"
        )
    try:
        freqs = np.array([float(tok) for tok in header[len(date_cols) :]])
    except ValueError:
        raise ConvertError(f"spectrum file {path}, row {header_index + 1}: band frequencies are not numbers") from None
    if freqs.size < 2 or np.any(np.diff(freqs) <= 0):
        raise ConvertError(f"spectrum file {path}, row {header_index + 1}: band frequencies must increase")
    if freqs[0] <= 0:
        raise ConvertError(f"spectrum file {path}, row {header_index + 1}: band frequency {freqs[0]:g} Hz; every "
                           "band must be above 0 Hz (a 0 Hz band has no wave: no wavenumber, no period)")
    has_minute = len(date_cols) >= 5
    hours: list[SpectrumHour] = []
    dropped = 0
    expected = len(date_cols) + freqs.size
    for i in range(header_index + 1, len(lines)):
        text = lines[i].strip()
        if not text or text.startswith("#"):
            continue  # newer files carry a second '#yr mo dy hr mn Hz' units line
        fields = text.split()
        if len(fields) != expected:
            raise ConvertError(
                f"spectrum file {path}, row {i + 1}: {len(fields)} fields, expected {expected} "
                f"({len(date_cols)} date columns + {freqs.size} bands)"
            )
        try:
            date = [int(v) for v in fields[: len(date_cols)]]
            values = np.array([float(v) for v in fields[len(date_cols) :]])
        except ValueError:
            raise ConvertError(f"spectrum file {path}, row {i + 1}: cannot read {text[:60]!r}... as numbers") from None
        if np.any(values >= MISSING_VALUE) or np.any(~np.isfinite(values)):
            dropped += 1
            continue
        if np.any(values < 0):
            raise ConvertError(f"spectrum file {path}, row {i + 1}: negative spectral density")
        year = date[0] + (1900 if date[0] >= 50 else 2000) if date[0] < 100 else date[0]
        minute = date[4] if has_minute else 0
        try:
            datetime.datetime(year, date[1], date[2], date[3], minute)
        except ValueError as err:
            raise ConvertError(f"spectrum file {path}, row {i + 1}: date {fields[: len(date_cols)]} is not a valid "
                               f"UTC time ({err}; month 1-12, hour 0-23, minute 0-59)") from None
        stamp = f"{year:04d}-{date[1]:02d}-{date[2]:02d} {date[3]:02d}:{minute:02d}"
        hours.append(SpectrumHour(path.name, i + 1, stamp, freqs, values))
    return hours, dropped


def gaussian_force_estimate(hour: SpectrumHour, depth: float, z: float, vehicle: Vehicle) -> float:
    """Cheap screening: 3 x the std of the Morison force for a Gaussian sea, max over horizontal/vertical, / u_max.

    For Gaussian u (std s) and independent du/dt (std sa): var = (C sa)^2 + Dl^2 s^2 + 3 Dq^2 s^4 +
    4 sqrt(2/pi) Dl Dq s^3. Only used to skip hours that are far outside the target range."""
    omega = 2 * math.pi * hour.freqs
    k = solve_dispersion(omega, depth)
    ch, sh = depth_transfer(k, depth, z)
    m = hour.density * np.diff(band_edges(hour.freqs))
    out = 0.0
    for axis, tf in ((0, ch), (2, sh)):
        s = math.sqrt(float(np.sum(m * (omega * tf) ** 2)))
        sa = math.sqrt(float(np.sum(m * (omega**2 * tf) ** 2)))
        c, dl, dq = vehicle.inertia_coefficient[axis], vehicle.linear_drag[axis], vehicle.quadratic_drag[axis]
        var = (c * sa) ** 2 + (dl * s) ** 2 + 3 * (dq * s * s) ** 2 + 4 * math.sqrt(2 / math.pi) * dl * dq * s**3
        out = max(out, 3.0 * math.sqrt(var) / vehicle.u_max[axis])
    return out


@dataclass
class SeaState:
    hour: SpectrumHour
    spectrum: np.ndarray  # site spectrum after the optional shoaling transfer
    components: WaveComponents
    direction_deg: float
    median_peak: float = float("nan")


def site_spectrum(hour: SpectrumHour, depth: float, buoy_depth: float | None) -> np.ndarray:
    """Optional linear shoaling from the buoy's depth to the site: S_site = K_s^2 S_buoy, K_s^2 = cg_buoy/cg_site."""
    if buoy_depth is None:
        return hour.density
    omega = 2 * math.pi * hour.freqs
    cg_site = group_velocity(omega, solve_dispersion(omega, depth), depth)
    cg_buoy = group_velocity(omega, solve_dispersion(omega, buoy_depth), buoy_depth)
    return hour.density * cg_buoy / cg_site


def hour_seed(seed: int, source_index: int, line: int) -> np.random.Generator:
    """Per-hour generator: a sea state's realisation depends on (seed, file, row) only, not on selection order."""
    return np.random.default_rng([int(seed), int(source_index), int(line)])


def make_sea_state(
    hour: SpectrumHour, source_index: int, args: argparse.Namespace, depth: float
) -> SeaState:
    rng = hour_seed(args.seed, source_index, hour.line)
    if args.direction is None:
        direction = float(rng.uniform(0.0, 360.0))
    else:
        direction = float(args.direction)
        rng.uniform()  # keep the phase stream identical whichever way the direction is chosen
    spectrum = site_spectrum(hour, depth, args.buoy_depth)
    comps = random_components(
        hour.freqs, spectrum, rng, args.sub_per_band, math.radians(direction), math.radians(args.spread)
    )
    return SeaState(hour, spectrum, comps, direction)


def _ramp(tau: np.ndarray, fade: float) -> tuple[np.ndarray, np.ndarray]:
    """Phase angle p(tau) = (pi/2) s(tau) with the smoothstep s = 3 tau^2 - 2 tau^3 on [0, 1], and dp/dt.

    s'(0) = s'(1) = 0, so the weights cos p / sin p have a continuous derivative: the dw/dt u term of the blended
    acceleration starts and ends at zero instead of jumping (a plain cos/sin ramp would step the force by
    ~ (pi / 2 fade) |u| (rho V + M_A), about 20 N for a 10-s fade)."""
    x = np.clip(tau, 0.0, 1.0)
    phase = 0.5 * math.pi * (3 * x**2 - 2 * x**3)
    dphase = np.where((tau > 0) & (tau < 1), 0.5 * math.pi * 6 * x * (1 - x) / fade, 0.0)
    return phase, dphase


def crossfade_weights(times: np.ndarray, segment: float, fade: float, index: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Power-complementary weights (w_k = cos p, w_{k+1} = sin p, so w_k^2 + w_{k+1}^2 = 1: independent seas
    keep their variance through a join) of segment `index` of `count`, nominally on [index L, (index+1) L],
    fading over +-fade/2 around each join. Returns (w, dw/dt) so that the blended velocity's derivative is exact."""
    if fade <= 0:
        inside = (times >= index * segment) & (times < (index + 1) * segment)
        return inside.astype(float), np.zeros_like(times)
    w = np.ones_like(times)
    dw = np.zeros_like(times)
    half = 0.5 * fade
    if index > 0:  # fade in across the start join
        phase, dphase = _ramp((times - (index * segment - half)) / fade, fade)
        w, dw = np.sin(phase), np.cos(phase) * dphase
    if index < count - 1:  # fade out across the end join
        phase, dphase = _ramp((times - ((index + 1) * segment - half)) / fade, fade)
        w_out, dw_out = np.cos(phase), -np.sin(phase) * dphase
        dw, w = dw * w_out + w * dw_out, w * w_out
    return w, dw


def waves_record(states: Sequence[SeaState], segment: float, fade: float, dt: float, depth: float, z: float,
                 vehicle: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate the sea states' realisations, `segment` s each, crossfaded over `fade` s at the joins.

    The blend is done on the water kinematics (u = sum w_k u_k, du/dt = sum w_k du_k/dt + dw_k/dt u_k), and the
    force is computed after it, so the record is one smooth, consistent flow through every join."""
    count = len(states)
    n = int(round(count * segment / dt))
    times = np.arange(n + 1) * dt
    vel = np.zeros((n + 1, 3))
    acc = np.zeros((n + 1, 3))
    for index, state in enumerate(states):
        w, dw = crossfade_weights(times, segment, fade, index, count)
        active = w > 1e-12  # cos(pi/2) is 6e-17, not 0: skip the segment where it has faded out
        if not active.any():
            continue
        v, a = wave_kinematics(state.components, times[active], depth, z)
        vel[active] += w[active, None] * v
        acc[active] += w[active, None] * a + dw[active, None] * v
    return times, morison_force(vel, acc, vehicle)


def single_state_force(state: SeaState, duration: float, dt: float, depth: float, z: float, vehicle: Vehicle) -> np.ndarray:
    times = np.arange(int(round(duration / dt)) + 1) * dt
    v, a = wave_kinematics(state.components, times, depth, z)
    return morison_force(v, a, vehicle)


def convert_waves(args: argparse.Namespace) -> dict[str, Any]:
    vehicle = load_vehicle(args.env_config)
    depth, z = float(args.depth), float(args.z)
    if not -depth < z < 0:
        raise ConvertError(f"--z must lie between -depth ({-depth}) and 0, got {z}")
    check_output(args.out, args.force)
    all_hours: list[tuple[int, SpectrumHour]] = []
    dropped_total = 0
    per_file = []
    for source_index, path in enumerate(args.inputs):
        hours, dropped = read_ndbc_spectra(path)
        per_file.append({"file": Path(path).name, "rows": len(hours) + dropped, "dropped_999": dropped})
        dropped_total += dropped
        all_hours += [(source_index, h) for h in hours]
    if not all_hours:
        raise ConvertError("no usable spectra in " + ", ".join(map(str, args.inputs)))
    hs_cap = args.breaking_ratio * depth
    lo, hi = args.target
    # Screening: skip breaking seas (Hs > 0.55 h, linear theory invalid) and hours whose Gaussian estimate is
    # far from the target; then evaluate a seeded random subset exactly.
    screened = []
    for source_index, hour in all_hours:
        if hour.hs > hs_cap:
            continue
        est = gaussian_force_estimate(hour, depth, z, vehicle)
        if 0.5 * lo <= est <= 2.0 * hi:
            screened.append((source_index, hour))
    rng = np.random.default_rng(args.seed)
    order = rng.permutation(len(screened))[: args.max_candidates]
    accepted: list[SeaState] = []
    evaluated = 0
    for idx in order:
        source_index, hour = screened[idx]
        state = make_sea_state(hour, source_index, args, depth)
        # judge the sea state on a realisation longer than its shipped segment: the 10-s peak of an irregular
        # sea varies a lot from window to window, and a 10-window median would select on noise
        peaks = window_peaks(single_state_force(state, args.eval_duration, args.dt, depth, z, vehicle), vehicle.u_max)
        state.median_peak = float(np.median(peaks.max(axis=1)))
        evaluated += 1
        if lo <= state.median_peak <= hi:
            accepted.append(state)
            if len(accepted) == args.hours:
                break
    if len(accepted) < args.hours:
        raise ConvertError(
            f"only {len(accepted)} of the {evaluated} evaluated hours give a median 10-s peak in "
            f"[{lo}, {hi}] x u_max (wanted --hours {args.hours}); widen --target, change --depth/--z or add spectra"
        )
    times, force = waves_record(accepted, args.segment, args.fade, args.dt, depth, z, vehicle)
    force = force * args.scale
    write_force_csv(args.out, times, force, args.force)
    report = {
        "kind": "waves",
        "inputs": per_file,
        "usable_hours": len(all_hours),
        "dropped_999_rows": dropped_total,
        "breaking_cap_hs_m": hs_cap,
        "screened_hours": len(screened),
        "evaluated_hours": evaluated,
        "selected": [
            {
                "file": s.hour.source,
                "row": s.hour.line,
                "time_utc": s.hour.stamp,
                "hs_m": round(s.hour.hs, 3),
                "tp_s": round(s.hour.tp, 2),
                "site_hs_m": round(4 * math.sqrt(float(np.sum(s.spectrum * np.diff(band_edges(s.hour.freqs))))), 3),
                "direction_deg": round(s.direction_deg, 1),
                "median_window_peak_over_umax": round(s.median_peak, 3),
            }
            for s in accepted
        ],
        "stats": record_stats(times, force, vehicle.u_max),
    }
    return report
