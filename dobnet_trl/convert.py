"""Converters: measured ocean records -> the plain force CSV `time_s,fx_N,fy_N,fz_N` the environment replays.

    python -m dobnet_trl.convert waves      --in SPEC.txt [SPEC.txt ...] --out waves.csv
    python -m dobnet_trl.convert turbulence --in ADV.csv --out turbulence.csv
    python -m dobnet_trl.convert record     --in MINE.csv --time-col t --fx-col Fx ... --out mine.csv
    python -m dobnet_trl.convert stats      FILE.csv [FILE.csv ...]

The force model (physics-reference.md section 6) is the fixed-body Morison form with the vehicle held at the
target: d = (rho V I + M_A) du_w/dt + D(u_w) u_w, with u_w the water velocity at the vehicle and the vehicle
numbers from conf/env/auv.yaml (VehicleParams: rho V = m for a neutrally buoyant vehicle, M_A = added mass).
This is offline preprocessing: numpy/scipy, clarity over speed.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import io
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from dobnet_trl import files

GRAVITY = 9.80665  # [m/s^2]
OUTPUT_COLUMNS = ("time_s", "fx_N", "fy_N", "fz_N")
DEFAULT_ENV_CONFIG = Path(__file__).resolve().parent.parent / "conf" / "env" / "auv.yaml"
WINDOW_STEPS = 200  # one episode: 200 steps of 0.05 s


class ConvertError(ValueError):
    """Unusable input or output; the message names the file (and the row where there is one)."""


# Resampling a record longer than this (20 M samples: 11.6 days at 0.05 s, 7 days at 32 Hz, ~0.5 GB of float64
# per array) is refused: a time column in the wrong unit (ms read as s) would otherwise ask for gigabytes.
MAX_RESAMPLED_SAMPLES = 20_000_000
# Time steps longer than this many median sample intervals are gaps in the record; they are bridged by linear
# interpolation, with a warning.
GAP_INTERVALS = 10.0


def _read_text(path: Path, what: str) -> str:
    try:
        return files.read_text(path)
    except ValueError as err:
        raise ConvertError(f"{what} {path}: {err}") from None
    except OSError as err:
        raise ConvertError(f"{what} {path}: cannot read it: {err.strerror or err}") from None


def warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


# ---------------------------------------------------------------------------------------------------------------
# Vehicle and force model
# ---------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Vehicle:
    """The vehicle numbers the Morison force needs, as float64 numpy vectors [3]."""

    inertia_coefficient: np.ndarray  # rho V + M_A [kg] (Froude-Krylov + added mass)
    linear_drag: np.ndarray  # Dl [N s/m]
    quadratic_drag: np.ndarray  # Dq [N s^2/m^2]
    u_max: np.ndarray  # thrust limit [N]
    inertia: np.ndarray  # M = m + M_A [kg] (for acceleration records)
    params: Any = field(repr=False)  # the torch VehicleParams (float64), for hydro_force

    @classmethod
    def from_config(cls, env_cfg: Mapping[str, Any]) -> "Vehicle":
        import torch

        from dobnet_trl.envs.physics import VehicleParams

        p = VehicleParams.from_config(env_cfg, dtype=torch.float64)
        return cls(
            inertia_coefficient=(p.displaced_mass + p.added_mass).numpy(),
            linear_drag=p.linear_drag.numpy(),
            quadratic_drag=p.quadratic_drag.numpy(),
            u_max=p.u_max.numpy(),
            inertia=p.inertia.numpy(),
            params=p,
        )


def load_vehicle(env_config: str | Path | None = None) -> Vehicle:
    """Vehicle numbers from an env yaml (default: the project's conf/env/auv.yaml)."""
    from omegaconf import OmegaConf

    path = Path(env_config) if env_config else DEFAULT_ENV_CONFIG
    if not path.is_file():
        raise ConvertError(f"env config {path}: file not found")
    return Vehicle.from_config(OmegaConf.to_container(OmegaConf.load(path), resolve=True))  # type: ignore[arg-type]


def morison_force(velocity: np.ndarray, acceleration: np.ndarray, vehicle: Vehicle) -> np.ndarray:
    """d = (rho V + M_A) du_w/dt + D(u_w) u_w per axis, [..., 3] -> [..., 3] in N.

    The drag is the environment's own hydro_force (same Dl, Dq), minus its restoring term: a water velocity
    exerts no buoyancy."""
    p = vehicle.params
    drag = hydro_force_np(velocity, p) - p.restoring.numpy()
    return vehicle.inertia_coefficient * acceleration + drag


def hydro_force_np(velocity: np.ndarray, params: Any) -> np.ndarray:
    import torch

    from dobnet_trl.envs.physics import hydro_force

    # a contiguous copy: torch refuses the negative strides filtfilt output can have
    return hydro_force(torch.as_tensor(np.ascontiguousarray(velocity, dtype=np.float64)), params).numpy()


# ---------------------------------------------------------------------------------------------------------------
# Linear (Airy) wave theory
# ---------------------------------------------------------------------------------------------------------------


def solve_dispersion(omega: np.ndarray | float, depth: float, g: float = GRAVITY, tol: float = 1e-13) -> np.ndarray:
    """Wavenumber k > 0 with omega^2 = g k tanh(k h), by Newton iteration (vectorised).

    Start from Fenton & McKee's explicit approximation (good to ~1 %), so a handful of iterations converge
    in both the deep (k -> omega^2/g) and the shallow (k -> omega/sqrt(g h)) limit."""
    omega = np.asarray(omega, dtype=np.float64)
    if depth <= 0:
        raise ValueError(f"water depth must be positive, got {depth}")
    if np.any(omega <= 0):
        raise ValueError("angular frequencies must be positive")
    k0 = omega**2 / g
    k = k0 / np.tanh((k0 * depth) ** 0.75) ** (2.0 / 3.0)
    for _ in range(50):
        th = np.tanh(k * depth)
        f = g * k * th - omega**2
        df = g * th + g * k * depth * (1.0 - th**2)
        step = f / df
        k = k - step
        if np.all(np.abs(step) <= tol * k):
            break
    return k


def group_velocity(omega: np.ndarray, k: np.ndarray, depth: float) -> np.ndarray:
    """c_g = (omega / k) * (1 + 2 k h / sinh(2 k h)) / 2 (deep-water limit when 2kh is large)."""
    kh2 = np.minimum(2.0 * k * depth, 700.0)  # sinh overflow guard; the ratio is 0 there anyway
    return 0.5 * omega / k * (1.0 + kh2 / np.sinh(kh2))


def depth_transfer(k: np.ndarray, depth: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Airy depth factors cosh(k(z+h))/sinh(kh) (horizontal) and sinh(k(z+h))/sinh(kh) (vertical).

    Written with exponentials so that deep-water components (kh of hundreds) do not overflow."""
    if not -depth <= z <= 0:
        raise ValueError(f"depth z must be in [-h, 0] = [{-depth}, 0], got {z}")
    s = z + depth
    # cosh(ks)/sinh(kh) = (e^{k(s-h)} + e^{-k(s+h)}) / (1 - e^{-2kh})
    denom = -np.expm1(-2.0 * k * depth)
    horizontal = (np.exp(k * (s - depth)) + np.exp(-k * (s + depth))) / denom
    vertical = (np.exp(k * (s - depth)) - np.exp(-k * (s + depth))) / denom
    return horizontal, vertical


def band_edges(freqs: np.ndarray) -> np.ndarray:
    """Edges half-way between band centres (end bands symmetric), so that width_i = (f_{i+1} - f_{i-1}) / 2."""
    f = np.asarray(freqs, dtype=np.float64)
    if f.size < 2 or np.any(np.diff(f) <= 0):
        raise ValueError("band centre frequencies must be >= 2 and strictly increasing")
    mid = 0.5 * (f[1:] + f[:-1])
    return np.concatenate([[f[0] - (mid[0] - f[0])], mid, [f[-1] + (f[-1] - mid[-1])]])


@dataclass
class WaveComponents:
    """A random-phase realisation of one sea state: component frequency [Hz], amplitude [m], phase, direction."""

    frequency: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    direction: np.ndarray  # propagation direction relative to the vehicle x axis [rad], per component


def random_components(
    freqs: np.ndarray,
    density: np.ndarray,
    rng: np.random.Generator,
    sub_per_band: int = 8,
    mean_direction: float = 0.0,
    spread: float = 0.0,
) -> WaveComponents:
    """Split each band into `sub_per_band` equal sub-bands with one component at a random frequency in each
    (no repeat period 1/df); a_j = sqrt(2 S_i df_j) with S constant over the band (keeps m0 per band exactly);
    phases U(0, 2 pi); directions mean_direction + N(0, spread) [rad]."""
    edges = band_edges(freqs)
    n = int(sub_per_band)
    if n < 1:
        raise ValueError("sub_per_band must be >= 1")
    frac = (np.arange(n) + rng.random((len(freqs), n))) / n  # [B, n] stratified positions in each band
    lo, width = edges[:-1, None], np.diff(edges)[:, None]
    f = lo + width * frac
    amp = np.sqrt(2.0 * np.maximum(density, 0.0)[:, None] * width / n) * np.ones_like(f)
    phase = rng.uniform(0.0, 2.0 * math.pi, size=f.shape)
    direction = mean_direction + spread * rng.standard_normal(size=f.shape)
    keep = (amp > 0).ravel() & (f > 0).ravel()
    return WaveComponents(f.ravel()[keep], amp.ravel()[keep], phase.ravel()[keep], direction.ravel()[keep])


def wave_kinematics(
    comps: WaveComponents, times: np.ndarray, depth: float, z: float, chunk: int = 4096
) -> tuple[np.ndarray, np.ndarray]:
    """Water velocity and acceleration [T, 3] at x = 0, depth z (Airy, sum over components), theta = phi - w t:

    u_h = sum a w Ch cos(theta),  du_h/dt = sum a w^2 Ch sin(theta)
    w   = sum a w Sh sin(theta),  dw/dt   = -sum a w^2 Sh cos(theta)
    and u_h is split onto x, y by each component's direction."""
    omega = 2.0 * math.pi * comps.frequency
    k = solve_dispersion(omega, depth)
    ch, sh = depth_transfer(k, depth, z)
    cb, sb = np.cos(comps.direction), np.sin(comps.direction)
    vel = np.zeros((len(times), 3))
    acc = np.zeros((len(times), 3))
    hv, ha = comps.amplitude * omega * ch, comps.amplitude * omega**2 * ch
    vv, va = comps.amplitude * omega * sh, comps.amplitude * omega**2 * sh
    for start in range(0, len(times), chunk):  # bounded memory: [chunk, components]
        t = times[start : start + chunk, None]
        theta = comps.phase - omega * t
        c, s = np.cos(theta), np.sin(theta)
        uh_c, ah_s = c * hv, s * ha
        sl = slice(start, start + chunk)
        vel[sl, 0], vel[sl, 1] = uh_c @ cb, uh_c @ sb
        acc[sl, 0], acc[sl, 1] = ah_s @ cb, ah_s @ sb
        vel[sl, 2] = s @ vv
        acc[sl, 2] = -(c @ va)
    return vel, acc


# ---------------------------------------------------------------------------------------------------------------
# NDBC spectral wave density files
# ---------------------------------------------------------------------------------------------------------------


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
    lines = _read_text(path, "spectrum file").splitlines()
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


def window_peaks(force: np.ndarray, u_max: np.ndarray, steps: int = WINDOW_STEPS) -> np.ndarray:
    """Peak |d_i| / u_max_i per axis over consecutive non-overlapping windows of `steps` periods ([W, 3]).

    A window holds steps + 1 samples (both ends, as an episode's table does)."""
    n = (len(force) - 1) // steps
    if n < 1:
        return np.zeros((0, 3))
    idx = np.arange(n)[:, None] * steps + np.arange(steps + 1)[None, :]
    return np.abs(force[idx]).max(axis=1) / u_max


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


# ---------------------------------------------------------------------------------------------------------------
# Generic CSV input
# ---------------------------------------------------------------------------------------------------------------


def read_columns(path: str | Path, columns: Sequence[str], delimiter: str = ",", what: str = "record") -> dict[str, np.ndarray]:
    """Read the named numeric columns of a delimited text file with a header row; every error names the file
    and the 1-based line (header = line 1 after any leading blank lines)."""
    path = Path(path)
    if not path.is_file():
        raise ConvertError(f"{what} {path}: file not found")
    text = _read_text(path, what)
    if delimiter in ("whitespace", "ws"):
        reader: Iterable[list[str]] = (line.split() for line in text.splitlines())
    else:
        reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter)
    line_no = 0
    header: list[str] | None = None
    for row in reader:
        line_no += 1
        if row and any(f.strip() for f in row):
            header = [h.strip() for h in row]
            break
    if header is None:
        raise ConvertError(f"{what} {path}: the file is empty")
    missing = [c for c in columns if c not in header]
    if missing:
        raise ConvertError(f"{what} {path}: missing column(s) {missing}; the header (line {line_no}) has {header}")
    idx = [header.index(c) for c in columns]
    rows: list[list[float]] = []
    lines: list[int] = []
    for row in reader:
        line_no += 1
        if not row or all(not f.strip() for f in row):
            continue
        try:
            values = [float(row[i]) for i in idx]
        except IndexError:
            raise ConvertError(f"{what} {path}, row {line_no}: only {len(row)} fields, the header has {len(header)}") from None
        except ValueError:
            raise ConvertError(f"{what} {path}, row {line_no}: cannot read {[row[i] for i in idx]} as numbers") from None
        bad = [c for c, v in zip(columns, values) if not math.isfinite(v)]
        if bad:
            raise ConvertError(f"{what} {path}, row {line_no}: NaN or infinite value in column(s) {bad}")
        rows.append(values)
        lines.append(line_no)
    if len(rows) < 2:
        raise ConvertError(f"{what} {path}: needs at least two data rows, found {len(rows)}")
    data = np.asarray(rows)
    out = {c: data[:, j] for j, c in enumerate(columns)}
    out["_line"] = np.asarray(lines)
    return out


def check_time(path: str | Path, time: np.ndarray, lines: np.ndarray, what: str = "record") -> None:
    step = np.diff(time)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        j = int(bad[0]) + 1
        raise ConvertError(
            f"{what} {path}, row {int(lines[j])}: time {time[j]} is not greater than the previous {time[j - 1]} "
            "(time must increase strictly)"
        )


def uniform_resample(time: np.ndarray, values: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation onto t0 + i dt (the inputs here are band-limited or already uniform)."""
    n = int(math.floor((time[-1] - time[0]) / dt + 1e-9)) + 1
    if n > MAX_RESAMPLED_SAMPLES:
        raise ConvertError(
            f"the record spans {time[-1] - time[0]:.6g} s, which is {n:,} samples of {dt:g} s (limit "
            f"{MAX_RESAMPLED_SAMPLES:,}): check the time unit (--time-scale) or cut the record")
    grid = time[0] + np.arange(n) * dt
    return grid, np.stack([np.interp(grid, time, values[:, j]) for j in range(values.shape[1])], axis=1)


# ---------------------------------------------------------------------------------------------------------------
# Turbulence (ADV velocity)
# ---------------------------------------------------------------------------------------------------------------


def turbulence_force(
    time: np.ndarray,
    velocity: np.ndarray,
    vehicle: Vehicle,
    cutoff_hz: float = 1.0,
    order: int = 4,
    sg_window_s: float = 0.5,
    sg_order: int = 3,
    mean: str = "force",
    trim_s: float = 2.0,
    dt_out: float = 0.05,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """ADV velocity [T, 3] -> force on the 20-Hz grid.

    1. resample to the median sample interval if the stamps are not uniform (filtfilt needs a uniform grid);
    2. zero-phase Butterworth low pass (body-scale averaging: eddies much smaller than the 0.8 m body exert
       no net force), designed at `order`, run forward-backward;
    3. Savitzky-Golay derivative of the filtered velocity (no noise amplification above the cut-off);
    4. Morison force on the filtered velocity, mean handling:
       'force'    -> force on the full flow, then its mean subtracted (the fluctuating load a vehicle holding
                     station in this current feels; the steady drag of the mean current is removed),
       'velocity' -> mean velocity removed before the force (eddies without the carrying current),
       'keep'     -> nothing removed (the mean current drag stays: a harder scenario);
    5. trim the filter's edge transients, resample to dt_out, time from 0."""
    from scipy import signal

    steps = np.diff(time)
    dt_in = float(np.median(steps))
    gaps = np.flatnonzero(steps > GAP_INTERVALS * dt_in)
    if gaps.size:
        j = int(gaps[np.argmax(steps[gaps])])
        warn(f"the velocity record has {gaps.size} time gap(s) longer than {GAP_INTERVALS:g} sample intervals "
             f"({GAP_INTERVALS * dt_in:.4g} s); the longest, {steps[j]:.6g} s from time {time[j]:.6g} s, and the "
             "others are bridged by linear interpolation (a straight line is not turbulence: cut the record there)")
    if np.max(np.abs(steps - dt_in)) > 1e-3 * dt_in:
        time, velocity = uniform_resample(time, velocity, dt_in)
    fs = 1.0 / dt_in
    if not 0 < cutoff_hz < 0.5 * fs:
        raise ConvertError(f"--cutoff {cutoff_hz} Hz must lie in (0, {0.5 * fs:.3f}) Hz (Nyquist of the input)")
    sos = signal.butter(order, cutoff_hz, btype="low", fs=fs, output="sos")
    window = max(sg_order + 2, int(round(sg_window_s * fs)) | 1)  # odd, longer than the polynomial order
    # scipy's forward-backward filter pads 3 x (2 sections + 1 - trailing zeros) samples at each end
    padlen = 3 * (2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum())))
    needed = max(padlen + 1, window)
    if len(time) < needed:
        raise ConvertError(
            f"the velocity record has {len(time)} samples; the order-{order} low pass run forward-backward needs "
            f"more than {padlen} and the {sg_window_s:g}-s Savitzky-Golay window {window}: give at least {needed} "
            "samples (a longer record)")
    filtered = signal.sosfiltfilt(sos, velocity, axis=0)
    accel = signal.savgol_filter(filtered, window, sg_order, deriv=1, delta=dt_in, axis=0)
    mean_velocity = filtered.mean(axis=0)
    if mean == "velocity":
        force = morison_force(filtered - mean_velocity, accel, vehicle)
    else:
        force = morison_force(filtered, accel, vehicle)
    mean_force = force.mean(axis=0)
    if mean == "force":
        force = force - mean_force
    elif mean not in ("velocity", "keep"):
        raise ConvertError(f"unknown mean handling {mean!r}; use force, velocity or keep")
    keep = (time >= time[0] + trim_s) & (time <= time[-1] - trim_s)
    if keep.sum() < 2:
        raise ConvertError(f"the record is shorter than twice --trim ({trim_s} s)")
    t_out, f_out = uniform_resample(time[keep], force[keep], dt_out)
    info = {
        "input_rate_hz": round(fs, 4),
        "mean_velocity_mps": [round(float(v), 4) for v in mean_velocity],
        "mean_force_full_flow_N": [round(float(v), 2) for v in mean_force],
        "filtered_velocity_std_mps": [round(float(v), 4) for v in filtered.std(axis=0)],
        "savgol_window_samples": window,
        "time_gaps_bridged": int(gaps.size),
    }
    return t_out - t_out[0], f_out, info


def convert_turbulence(args: argparse.Namespace) -> dict[str, Any]:
    vehicle = load_vehicle(args.env_config)
    check_output(args.out, args.force)
    cols = [args.time_col, *args.vel_cols]
    data = read_columns(args.input, cols, args.delimiter, what="velocity record")
    time = data[args.time_col] * args.time_scale
    check_time(args.input, time, data["_line"], what="velocity record")
    velocity = np.stack([data[c] for c in args.vel_cols], axis=1)
    mean = "keep" if args.keep_mean else args.remove_mean
    t, force, info = turbulence_force(
        time, velocity, vehicle, args.cutoff, args.order, args.savgol_window, args.savgol_order, mean, args.trim, args.dt
    )
    force = force * args.scale
    write_force_csv(args.out, t, force, args.force)
    return {"kind": "turbulence", "input": Path(args.input).name, "mean_handling": mean, **info,
            "stats": record_stats(t, force, vehicle.u_max)}


# ---------------------------------------------------------------------------------------------------------------
# A user's own record
# ---------------------------------------------------------------------------------------------------------------


def convert_record(args: argparse.Namespace) -> dict[str, Any]:
    check_output(args.out, args.force)
    axis_cols = [args.fx_col, args.fy_col, args.fz_col]
    if all(c is None for c in axis_cols):
        raise ConvertError("give at least one of --fx-col, --fy-col, --fz-col")
    wanted = [args.time_col] + [c for c in axis_cols if c is not None]
    data = read_columns(args.input, wanted, args.delimiter)
    time = data[args.time_col] * args.time_scale
    check_time(args.input, time, data["_line"])
    values = np.stack([data[c] if c is not None else np.zeros_like(time) for c in axis_cols], axis=1)
    vehicle = load_vehicle(args.env_config)
    if args.quantity == "acceleration":
        # d = M a for a vehicle whose own motion is the response to d alone (the paper's unactuated-IMU
        # method without the drag term); gravity must already be removed (or use --remove-mean).
        values = values * vehicle.inertia
    if args.remove_mean:
        values = values - values.mean(axis=0)
    values = values * args.scale
    if args.dt is not None:
        time, values = uniform_resample(time, values, args.dt)
    time = time - time[0]
    write_force_csv(args.out, time, values, args.force, precision=args.precision, time_precision=6)
    if time[-1] < WINDOW_STEPS * 0.05:
        print(f"warning: {args.out} lasts {time[-1]:.2f} s, shorter than one 10-s episode", file=sys.stderr)
    return {"kind": "record", "input": Path(args.input).name, "quantity": args.quantity,
            "stats": record_stats(time, values, vehicle.u_max)}


# ---------------------------------------------------------------------------------------------------------------
# Output and statistics
# ---------------------------------------------------------------------------------------------------------------


def check_output(path: str | Path, overwrite: bool) -> None:
    """Before any work: the output may be replaced only with --force, and its folder must exist and be writable."""
    path = Path(path)
    if path.is_dir():
        raise ConvertError(f"output {path} is a folder; name a file")
    if path.exists() and not overwrite:
        raise ConvertError(f"output {path} already exists; pass --force to overwrite it")
    if not path.parent.exists():
        raise ConvertError(f"output {path}: folder {path.parent} does not exist")
    try:
        files.check_writable_folder(path.parent, f"output {path}")
    except PermissionError as err:
        raise ConvertError(str(err)) from None


def write_output(path: Path, write: Any) -> None:
    """Staged write; a failure (read-only folder, disk full) is a ConvertError and leaves no temporary file."""
    try:
        files.write_atomic(path, write)
    except OSError as err:
        raise ConvertError(f"output {path}: cannot write it: {err.strerror or err}") from None


def write_force_csv(path: str | Path, time: np.ndarray, force: np.ndarray, overwrite: bool = False,
                    precision: int = 3, time_precision: int = 4) -> None:
    """Write time_s,fx_N,fy_N,fz_N (atomic: a temporary file renamed into place, so a failure leaves no
    half-written record)."""
    path = Path(path)
    check_output(path, overwrite)
    if not np.all(np.isfinite(force)) or not np.all(np.diff(time) > 0):
        raise ConvertError(f"output {path}: refusing to write a non-finite or non-monotonic record")
    data = np.column_stack([time, force])
    write_output(path, lambda tmp: np.savetxt(tmp, data, delimiter=",", header=",".join(OUTPUT_COLUMNS), comments="",
                                              fmt=[f"%.{time_precision}f"] + [f"%.{precision}f"] * 3))


def quantiles(x: np.ndarray, qs: Sequence[float] = (0.05, 0.25, 0.5, 0.75, 0.95)) -> dict[str, float]:
    out = {f"q{int(round(q * 100)):02d}": round(float(np.quantile(x, q)), 3) for q in qs}
    out["min"], out["max"] = round(float(x.min()), 3), round(float(x.max()), 3)
    return out


def peak_summary(peaks: np.ndarray) -> dict[str, Any]:
    """peaks [W, 3] per-axis window peak / u_max -> distribution of the max over axes, and per axis."""
    overall = peaks.max(axis=1)
    return {
        "windows": int(len(peaks)),
        "peak_over_umax": quantiles(overall),
        "fraction_in_1.0_1.5": round(float(np.mean((overall >= 1.0) & (overall <= 1.5))), 3),
        "fraction_above_1.0": round(float(np.mean(overall > 1.0)), 3),
        "per_axis_median_peak_over_umax": [round(float(v), 3) for v in np.median(peaks, axis=0)],
    }


def record_stats(time: np.ndarray, force: np.ndarray, u_max: np.ndarray) -> dict[str, Any]:
    """Duration, per-axis rms/mean and the distribution of the 10-s window peak (non-overlapping windows)."""
    peaks = window_peaks(force, u_max)
    return {
        "duration_s": round(float(time[-1] - time[0]), 2),
        "samples": int(len(time)),
        "rms_N": [round(float(v), 2) for v in np.sqrt(np.mean(force**2, axis=0))],
        "mean_N": [round(float(v), 2) for v in force.mean(axis=0)],
        "abs_max_N": [round(float(v), 1) for v in np.abs(force).max(axis=0)],
        **peak_summary(peaks),
    }


def summed_window_stats(records: Sequence[np.ndarray], u_max: np.ndarray, windows: int, seed: int,
                        steps: int = WINDOW_STEPS) -> dict[str, Any]:
    """Monte-Carlo distribution of the window peak of a sum of records, each from its own uniform random offset
    (what disturbance=collected does per episode)."""
    rng = np.random.default_rng(seed)
    total = np.zeros((windows, steps + 1, 3))
    for rec in records:
        if len(rec) < steps + 1:
            raise ConvertError("a record is shorter than one window")
        offsets = rng.integers(0, len(rec) - steps, size=windows)
        total += rec[offsets[:, None] + np.arange(steps + 1)[None, :]]
    peaks = np.abs(total).max(axis=1) / u_max
    return {**peak_summary(peaks), "rms_N": [round(float(v), 2) for v in np.sqrt(np.mean(total**2, axis=(0, 1)))]}


def run_stats(args: argparse.Namespace) -> dict[str, Any]:
    from dobnet_trl.envs.disturbances import DisturbanceDataError, read_force_csv

    vehicle = load_vehicle(args.env_config)
    records, report = [], {"kind": "stats", "files": {}}
    for name in args.files:
        try:
            t, f = read_force_csv(name)
        except DisturbanceDataError as exc:
            raise ConvertError(str(exc)) from None
        t, f = t.numpy(), f.numpy()
        if np.max(np.abs(np.diff(t) - args.dt)) > 1e-6:
            t, f = uniform_resample(t, f, args.dt)
        records.append(f)
        report["files"][str(name)] = record_stats(t, f, vehicle.u_max)
    if len(records) > 1:
        report["sum_random_offsets"] = summed_window_stats(records, vehicle.u_max, args.windows, args.seed)
    return report


# ---------------------------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------------------------


def _pair(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOW,HIGH, got {text!r}") from None
    if not 0 < lo <= hi:
        raise argparse.ArgumentTypeError(f"need 0 < LOW <= HIGH, got {text!r}")
    return lo, hi


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m dobnet_trl.convert",
        description="Turn measured ocean records into the force CSV (time_s,fx_N,fy_N,fz_N) that "
        "disturbance=recorded / wave_spectrum / turbulence / collected replay. Every subcommand has --help.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="{waves,turbulence,record,stats}")

    def common(p: argparse.ArgumentParser, out: bool = True) -> None:
        p.add_argument("--env-config", default=None, help=f"vehicle yaml (default {DEFAULT_ENV_CONFIG})")
        if out:
            p.add_argument("--out", required=True, help="output CSV path")
            p.add_argument("--force", action="store_true", help="overwrite an existing output (--out, --report)")
            p.add_argument("--scale", type=float, default=1.0, help="multiply the output force (default 1: physical)")
        else:
            p.add_argument("--force", action="store_true", help="overwrite an existing --report")
        p.add_argument("--report", default=None,
                       help="also write the statistics report as JSON to this path (not --out, not an input)")

    w = sub.add_parser("waves", help="NDBC spectral wave density -> irregular-wave Morison force",
                       description="Random-phase irregular waves from NDBC spectra (both the '#YY ... mm' and the "
                       "older 2-digit-year layout; 999 rows dropped), Airy kinematics at depth z in water depth h, "
                       "Morison force on the vehicle held at the target. Hours are selected whose realisation has a "
                       "median 10-s window peak (max over axes of |d_i|/u_max_i) inside --target; each gets "
                       "--segment seconds, crossfaded into the next.")
    w.add_argument("--in", dest="inputs", nargs="+", required=True, help="NDBC spectral density file(s)")
    w.add_argument("--depth", type=float, default=8.0, help="water depth h at the site [m] (default 8)")
    w.add_argument("--z", type=float, default=-1.5, help="vehicle depth, z = 0 at the still water level [m] (default -1.5)")
    w.add_argument("--buoy-depth", type=float, default=None,
                   help="shoal the buoy spectrum from this depth to --depth (K_s^2 = cg_buoy/cg_site); default: none")
    w.add_argument("--breaking-ratio", type=float, default=0.55, help="skip hours with Hs > ratio * depth (default 0.55)")
    w.add_argument("--target", type=_pair, default=(1.0, 1.5),
                   help="accepted median window peak / u_max, LOW,HIGH (default 1.0,1.5)")
    w.add_argument("--hours", type=int, default=24, help="number of sea states to concatenate (default 24)")
    w.add_argument("--segment", type=float, default=100.0, help="seconds per sea state in the output (default 100)")
    w.add_argument("--eval-duration", type=float, default=300.0,
                   help="length of the realisation each candidate hour is judged on [s] (default 300)")
    w.add_argument("--fade", type=float, default=10.0, help="crossfade length at each join [s] (default 10)")
    w.add_argument("--sub-per-band", type=int, default=8, help="components per spectral band (default 8)")
    w.add_argument("--direction", type=float, default=None,
                   help="mean propagation direction vs the vehicle x axis [deg]; default: random per hour (seeded)")
    w.add_argument("--spread", type=float, default=20.0,
                   help="directional spread: std of each component's direction about the mean [deg] (default 20; 0 = long-crested)")
    w.add_argument("--max-candidates", type=int, default=400, help="hours evaluated at most (default 400)")
    w.add_argument("--dt", type=float, default=0.05, help="output sample interval [s] (default 0.05)")
    w.add_argument("--seed", type=int, default=0, help="seed of the hour choice, phases and directions (default 0)")
    common(w)

    t = sub.add_parser("turbulence", help="ADV velocity CSV -> turbulent-flow Morison force",
                       description="Measured water velocity (e.g. the 32-Hz ADV record) -> zero-phase Butterworth "
                       "low pass (body-scale averaging), Savitzky-Golay derivative after filtering, Morison force "
                       "on the vehicle held at the target, mean removed (default: the mean force of the full flow), "
                       "resampled to --dt. The velocity axes are taken as the vehicle axes.")
    t.add_argument("--in", dest="input", required=True, help="velocity CSV with a header row")
    t.add_argument("--time-col", default="time_s", help="time column (default time_s)")
    t.add_argument("--vel-cols", nargs=3, default=["u_mps", "v_mps", "w_mps"], metavar=("X", "Y", "Z"),
                   help="velocity columns in m/s along the vehicle x, y, z (default u_mps v_mps w_mps)")
    t.add_argument("--time-scale", type=float, default=1.0, help="multiply time by this to get seconds (default 1)")
    t.add_argument("--delimiter", default=",", help="field delimiter, or 'whitespace' (default ',')")
    t.add_argument("--cutoff", type=float, default=1.0, help="low-pass cut-off [Hz] (default 1.0)")
    t.add_argument("--order", type=int, default=4, help="Butterworth order (run forward-backward; default 4)")
    t.add_argument("--savgol-window", type=float, default=0.5, help="Savitzky-Golay window [s] (default 0.5)")
    t.add_argument("--savgol-order", type=int, default=3, help="Savitzky-Golay polynomial order (default 3)")
    mean = t.add_mutually_exclusive_group()
    mean.add_argument("--remove-mean", choices=("force", "velocity"), default="force",
                      help="'force' (default): force on the full flow minus its mean; 'velocity': mean flow removed first")
    mean.add_argument("--keep-mean", action="store_true", help="keep the mean-current drag (a harder scenario)")
    t.add_argument("--trim", type=float, default=2.0, help="seconds cut at each end (filter edge transients; default 2)")
    t.add_argument("--dt", type=float, default=0.05, help="output sample interval [s] (default 0.05)")
    common(t)

    r = sub.add_parser("record", help="your own force/acceleration record -> the plain force CSV",
                       description="Pick the time and force (or acceleration) columns of a delimited text file and "
                       "write time_s,fx_N,fy_N,fz_N for disturbance=recorded disturbance.path=OUT.csv. An omitted "
                       "axis is written as zeros. Errors name the file and the row.")
    r.add_argument("--in", dest="input", required=True, help="input file with a header row")
    r.add_argument("--time-col", required=True, help="time column")
    r.add_argument("--fx-col", default=None, help="x column (force in N, or acceleration in m/s^2)")
    r.add_argument("--fy-col", default=None, help="y column")
    r.add_argument("--fz-col", default=None, help="z column")
    r.add_argument("--quantity", choices=("force", "acceleration"), default="force",
                   help="'acceleration': multiply by the vehicle inertia M = m + added mass per axis (gravity removed first)")
    r.add_argument("--time-scale", type=float, default=1.0, help="multiply time by this to get seconds (e.g. 0.001 for ms)")
    r.add_argument("--delimiter", default=",", help="field delimiter, or 'whitespace' (default ',')")
    r.add_argument("--remove-mean", action="store_true", help="subtract the mean of each axis")
    r.add_argument("--dt", type=float, default=None, help="resample to this interval [s] (default: keep the samples)")
    r.add_argument("--precision", type=int, default=4, help="decimals of the force columns (default 4)")
    common(r)

    s = sub.add_parser("stats", help="10-s window peak / rms statistics of force CSVs (and of their random-offset sum)",
                       description="Per file: duration, rms, and the distribution over non-overlapping 10-s windows "
                       "of the peak max_i |d_i| / u_max_i. With several files: also the same for their sum with "
                       "independent random offsets (as disturbance=collected draws it).")
    s.add_argument("files", nargs="+", help="force CSVs (builtin:NAME for the shipped ones)")
    s.add_argument("--windows", type=int, default=5000, help="Monte-Carlo windows for the sum (default 5000)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--dt", type=float, default=0.05, help="grid the statistics use [s] (default 0.05)")
    common(s, out=False)
    return parser


COMMANDS = {"waves": convert_waves, "turbulence": convert_turbulence, "record": convert_record, "stats": run_stats}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import torch

    torch.set_num_threads(1)  # a small offline job: do not compete for the shared cores
    try:
        if args.report:
            check_report(args)  # before the conversion: a refused report must not cost the run
        report = COMMANDS[args.command](args)
        text = json.dumps(report, indent=2)
        if args.report:
            write_output(Path(args.report), files.text_writer(text + "\n"))
    except ConvertError as exc:
        print(f"dobnet-convert {args.command}: error: {exc}", file=sys.stderr)
        return 2
    print(text)
    return 0


def check_report(args: argparse.Namespace) -> None:
    """--report must not be the CSV --out writes, nor an input, nor an existing file without --force."""
    report = Path(args.report).resolve()
    inputs = [args.input] if getattr(args, "input", None) else list(getattr(args, "inputs", None) or [])
    inputs += [f for f in getattr(args, "files", None) or [] if not str(f).startswith("builtin:")]
    if getattr(args, "out", None) and Path(args.out).resolve() == report:
        raise ConvertError(f"--report {args.report} is the --out file: give the report its own name (e.g. .json)")
    if any(Path(f).resolve() == report for f in inputs):
        raise ConvertError(f"--report {args.report} is an input file: give the report its own name")
    check_output(args.report, args.force)


if __name__ == "__main__":
    sys.exit(main())
