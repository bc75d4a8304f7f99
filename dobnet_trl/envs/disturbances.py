"""Disturbance sources d(t) [N], batched: each environment draws its own realisation per episode.

Every source produces, at reset, a table of d on the integrator's stage-time grid of one whole episode:
shape [num_envs, 2 * substeps * max_steps + 1, 3] at times t_i = i * h / 2 (h = dt / substeps). The
environment then reads three rows per RK4 step (start, middle, end), and the trajectory-optimisation oracle
reads the whole table: both integrate exactly the same d(t).
"""

from __future__ import annotations

import csv
import io
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch

from dobnet_trl.files import read_text

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
CSV_COLUMNS = ("time_s", "fx_N", "fy_N", "fz_N")
SOURCE_KINDS = ("none", "sinusoid", "recorded", "collected")
# A record force beyond this many u_max is refused, before it turns the states into NaN (reported as a NaN action).
# Measured with rise, dobc and trajopt: a force alternating +-60 kN every 0.05 s stays finite, +-120 kN makes the
# RK4 step unstable (the quadratic drag becomes stiff), 1e30 N overflows float32 at once. 100 x u_max (12 kN) keeps
# a factor 5 below that and is 70x the largest scenario (1.5 u_max): a record above it is a unit mistake, not a sea.
MAX_FORCE_OVER_UMAX = 100.0
# The record is resampled onto the integrator's stage grid (12.5 ms by default) and kept in memory twice (float64
# and the simulation dtype): 20 M points are 69 h at 12.5 ms, 0.5 GB as float64.
MAX_RECORD_POINTS = 20_000_000


class DisturbanceDataError(ValueError):
    """A disturbance record is unusable; the message names the file and the row."""


@dataclass(frozen=True)
class EpisodeGrid:
    """The time grid one episode's disturbance table is sampled on."""

    dt: float
    substeps: int
    max_steps: int

    @property
    def spacing(self) -> float:
        return self.dt / self.substeps / 2.0

    @property
    def num_points(self) -> int:
        return 2 * self.substeps * self.max_steps + 1

    @property
    def duration(self) -> float:
        return self.dt * self.max_steps

    def times(self, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> torch.Tensor:
        return torch.arange(self.num_points, device=device, dtype=dtype) * self.spacing


class Disturbance(ABC):
    """A batched source of per-episode disturbance realisations."""

    def __init__(self, grid: EpisodeGrid, u_max: torch.Tensor):
        self.grid = grid
        self.u_max = u_max

    @abstractmethod
    def sample(self, num_envs: int, generator: torch.Generator, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
        """Draw num_envs independent episode tables [num_envs, grid.num_points, 3]."""


class NoDisturbance(Disturbance):
    def sample(self, num_envs, generator, device, dtype):
        return torch.zeros(num_envs, self.grid.num_points, 3, device=device, dtype=dtype)


class SinusoidDisturbance(Disturbance):
    """d_i(t) = sum_k A_ik sin(2 pi t / T_ik + phi_ik), scaled so that the episode's realised peak is kappa_i u_max_i.

    "Realised" means on the episode table: the stage-time samples t_i = i h / 2 that the integrator (and the
    trajectory-optimisation oracle) actually read, so max_i |table_i| = kappa * u_max holds to rounding and every
    episode truly exceeds the thrusters by kappa ~ U(peak_ratio_range) on every axis. Between two samples (25 ms
    apart by default) the continuous sum of sines can rise above the sampled peak by a few 1e-4 relative at most
    (periods >= 2 s). With `peak_grid_dt` set finer than the table spacing, the continuous peak is also measured on
    that grid and the amplitude chosen so that BOTH the table peak and the fine-grid peak lie in the range (the
    fine-grid peak equals kappa unless that would push the table peak under the range's low end).
    """

    # Chunk the evaluation so that memory stays bounded for thousands of environments.
    _CHUNK = 1024

    def __init__(
        self,
        grid: EpisodeGrid,
        u_max: torch.Tensor,
        num_components: int = 3,
        weight_range: Sequence[float] = (0.2, 1.0),
        period_range: Sequence[float] = (3.0, 10.0),
        peak_ratio_range: Sequence[float] = (1.3, 1.5),
        peak_grid_dt: float | None = None,
    ):
        super().__init__(grid, u_max)
        for name, rng in (("weight_range", weight_range), ("period_range", period_range), ("peak_ratio_range", peak_ratio_range)):
            if len(rng) != 2 or not (0 < float(rng[0]) <= float(rng[1])):
                raise ValueError(f"disturbance.{name} must be [low, high] with 0 < low <= high, got {list(rng)}")
        if int(num_components) < 1:
            raise ValueError(f"disturbance.num_components must be >= 1, got {num_components}")
        if peak_grid_dt is not None and not 0 < float(peak_grid_dt) <= grid.spacing:
            raise ValueError(f"disturbance.peak_grid_dt must be null or in (0, {grid.spacing}], got {peak_grid_dt}")
        self.num_components = int(num_components)
        self.weight_range = tuple(map(float, weight_range))
        self.period_range = tuple(map(float, period_range))
        self.peak_ratio_range = tuple(map(float, peak_ratio_range))
        self.peak_grid_dt = None if peak_grid_dt is None or float(peak_grid_dt) >= grid.spacing else float(peak_grid_dt)

    @staticmethod
    def _uniform(shape, low, high, generator, device, dtype):
        return low + (high - low) * torch.rand(shape, generator=generator, device=device, dtype=dtype)

    def _draw(self, num_envs: int, generator: torch.Generator, device, dtype) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        shape = (num_envs, 3, self.num_components)
        weights = self._uniform(shape, *self.weight_range, generator, device, dtype)
        periods = self._uniform(shape, *self.period_range, generator, device, dtype)
        phases = self._uniform(shape, 0.0, 2 * math.pi, generator, device, dtype)
        kappa = self._uniform((num_envs, 3), *self.peak_ratio_range, generator, device, dtype)
        u_max = self.u_max.to(device, dtype)
        table = torch.empty(num_envs, self.grid.num_points, 3, device=device, dtype=dtype)
        realised = torch.empty(num_envs, 3, device=device, dtype=dtype)
        scale = torch.empty(num_envs, 3, device=device, dtype=dtype)
        for start in range(0, num_envs, self._CHUNK):  # bounded-memory chunks, each fully batched
            sl = slice(start, start + self._CHUNK)
            raw = _sum_of_sines_uniform(weights[sl], periods[sl], phases[sl], self.grid.spacing, self.grid.num_points)
            peak = raw.abs().amax(-1)
            if self.peak_grid_dt is None:
                scale[sl] = kappa[sl] * u_max / peak
                realised[sl] = kappa[sl]
            else:
                fine_t = torch.arange(
                    int(round(self.grid.duration / self.peak_grid_dt)) + 1, device=device, dtype=torch.float64
                ) * self.peak_grid_dt
                fine = _sum_of_sines(weights[sl].double(), periods[sl].double(), phases[sl].double(), fine_t)
                fine_peak = torch.maximum(fine.abs().amax(-1).to(dtype), peak)
                scale[sl] = torch.maximum(kappa[sl] * u_max / fine_peak, self.peak_ratio_range[0] * u_max / peak)
                realised[sl] = scale[sl] * fine_peak / u_max
            table[sl] = (raw * scale[sl].unsqueeze(-1)).transpose(-1, -2)
        params = {"amplitude": weights * scale.unsqueeze(-1), "period": periods, "phase": phases, "peak_ratio": realised}
        return params, table

    def draw_parameters(self, num_envs: int, generator: torch.Generator, device, dtype) -> dict[str, torch.Tensor]:
        """Amplitudes, periods and phases [N, 3, K] with the peak normalisation applied, and the realised peak
        ratio [N, 3] (the same draws as `sample` with the same generator state)."""
        return self._draw(num_envs, generator, device, dtype)[0]

    def sample(self, num_envs, generator, device, dtype):
        return self._draw(num_envs, generator, device, dtype)[1]


def _sum_of_sines(amplitude: torch.Tensor, period: torch.Tensor, phase: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """sum_k A_k sin(2 pi t / T_k + phi_k) for [N, 3, K] parameters and times [S] -> [N, 3, S].

    One [N, 3, K, S] sine evaluation and a batched [1, K] @ [K, S] product: no loop over components or envs.
    """
    arg = torch.addcmul(phase.unsqueeze(-1), (2 * math.pi / period).unsqueeze(-1), t.to(phase.dtype))
    return (amplitude.unsqueeze(-2) @ arg.sin_()).squeeze(-2)


def _sum_of_sines_uniform(amplitude: torch.Tensor, period: torch.Tensor, phase: torch.Tensor, spacing: float,
                          num: int) -> torch.Tensor:
    """`_sum_of_sines` on the uniform grid t_i = i * spacing, i < num, with ~12x fewer sine evaluations.

    Writing i = a * B + b (B ~ sqrt(num)), sin(w t_i + phi) = sin(w a B dt + phi) cos(w b dt) + cos(w a B dt + phi)
    sin(w b dt): the sum over components becomes one batched [A, 2K] @ [2K, B] product per (env, axis).
    """
    block = math.isqrt(max(num - 1, 0)) + 1
    blocks = -(-num // block)
    omega = (2 * math.pi / period).unsqueeze(-1)  # [N, 3, K, 1]
    a = torch.arange(blocks, device=phase.device, dtype=phase.dtype) * (block * spacing)
    b = torch.arange(block, device=phase.device, dtype=phase.dtype) * spacing
    arg_a = torch.addcmul(phase.unsqueeze(-1), omega, a)  # [N, 3, K, A]
    arg_b = omega * b  # [N, 3, K, B]
    w = amplitude.unsqueeze(-1)
    left = torch.cat([w * arg_a.sin(), w * arg_a.cos()], -2)  # [N, 3, 2K, A]
    right = torch.cat([arg_b.cos(), arg_b.sin()], -2)  # [N, 3, 2K, B]
    return (left.transpose(-1, -2) @ right).reshape(*amplitude.shape[:-1], blocks * block)[..., :num]


def resolve_path(path: str | Path) -> Path:
    """'builtin:NAME' names a record shipped in dobnet_trl/data; anything else is a filesystem path."""
    text = str(path)
    if text.startswith("builtin:"):
        return DATA_DIR / text[len("builtin:") :]
    return Path(text).expanduser()


@lru_cache(maxsize=16)
def _read_force_csv_cached(path: str, mtime_ns: int) -> tuple[torch.Tensor, torch.Tensor, int]:
    return _parse_force_csv(Path(path))


def _read_force_csv(path: str | Path) -> tuple[torch.Tensor, torch.Tensor, int]:
    resolved = resolve_path(path)
    if not resolved.is_file():
        raise DisturbanceDataError(f"disturbance record {resolved}: file not found")
    time, force, last_line = _read_force_csv_cached(str(resolved), resolved.stat().st_mtime_ns)
    return time.clone(), force.clone(), last_line  # the cache keeps its own copy: callers may modify theirs


def read_force_csv(path: str | Path) -> tuple[torch.Tensor, torch.Tensor]:
    """Read and validate a force record: returns (time [T] float64, force [T, 3] float64).

    Errors name the file and the 1-based line of the offending row (the header is line 1).
    """
    time, force, _ = _read_force_csv(path)
    return time, force


def _parse_force_csv(path: Path) -> tuple[torch.Tensor, torch.Tensor, int]:
    try:
        text = read_text(path)
    except ValueError as err:
        raise DisturbanceDataError(f"disturbance record {path}: {err}") from None
    with io.StringIO(text, newline="") as handle:
        reader = csv.reader(handle)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DisturbanceDataError(f"disturbance record {path}: the file is empty") from None
        missing = [c for c in CSV_COLUMNS if c not in header]
        if missing:
            raise DisturbanceDataError(
                f"disturbance record {path}: missing column(s) {missing} in header {header}; "
                f"expected {','.join(CSV_COLUMNS)}"
            )
        cols = [header.index(c) for c in CSV_COLUMNS]
        rows: list[list[float]] = []
        last_line = 1
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not field.strip() for field in row):
                continue
            try:
                values = [float(row[c]) for c in cols]
            except (IndexError, ValueError):
                raise DisturbanceDataError(f"disturbance record {path}, row {line_no}: cannot read {row!r} as numbers") from None
            if any(math.isnan(v) or math.isinf(v) for v in values):
                raise DisturbanceDataError(f"disturbance record {path}, row {line_no}: NaN or infinite value in {row!r}")
            if rows and values[0] <= rows[-1][0]:
                raise DisturbanceDataError(
                    f"disturbance record {path}, row {line_no}: time_s {values[0]} is not strictly greater than "
                    f"the previous {rows[-1][0]} (time must increase monotonically)"
                )
            rows.append(values)
            last_line = line_no
    if len(rows) < 2:
        raise DisturbanceDataError(f"disturbance record {path}: needs at least two data rows, found {len(rows)}")
    data = torch.tensor(rows, dtype=torch.float64)
    return data[:, 0].contiguous(), data[:, 1:].contiguous(), last_line


def resample_uniform(time: torch.Tensor, force: torch.Tensor, spacing: float) -> torch.Tensor:
    """Linear interpolation of a record onto a uniform grid starting at time[0] with the given spacing."""
    num = int(math.floor((float(time[-1]) - float(time[0])) / spacing + 1e-9)) + 1
    query = float(time[0]) + torch.arange(num, dtype=torch.float64) * spacing
    idx = torch.searchsorted(time, query, right=True).clamp(1, time.numel() - 1)
    t0, t1 = time[idx - 1], time[idx]
    w = ((query - t0) / (t1 - t0)).clamp(0.0, 1.0).unsqueeze(-1)
    return force[idx - 1] * (1 - w) + force[idx] * w


class RecordedDisturbance(Disturbance):
    """Replay of a measured force record, each episode from a seeded random offset (multiple of the grid step)."""

    def __init__(self, grid: EpisodeGrid, u_max: torch.Tensor, path: str | Path, scale: float = 1.0, remove_mean: bool = False):
        super().__init__(grid, u_max)
        self.path = resolve_path(path)
        time, force, last_line = _read_force_csv(self.path)
        if remove_mean:
            force = force - force.mean(0)
        record_duration = float(time[-1] - time[0])
        points = int(math.floor(record_duration / grid.spacing + 1e-9)) + 1
        if points > MAX_RECORD_POINTS:
            raise DisturbanceDataError(
                f"disturbance record {self.path}: it spans {record_duration:.6g} s (time_s {float(time[0]):g} to "
                f"{float(time[-1]):g}, row {last_line}), which is {points:,} samples on the {grid.spacing:g}-s "
                f"integrator grid ({points * 24 / 1e9:.3g} GB); the limit is {MAX_RECORD_POINTS:,} "
                f"({MAX_RECORD_POINTS * grid.spacing / 3600:.0f} h): check that time_s is in seconds, or cut the record")
        scaled = force * float(scale)
        limit = MAX_FORCE_OVER_UMAX * u_max.detach().to("cpu", torch.float64).abs().max()
        over = (scaled.abs() > limit).any(-1)
        if not math.isfinite(float(scale)) or bool(over.any()):
            i = int(over.nonzero()[0, 0]) if bool(over.any()) else 0
            raise DisturbanceDataError(
                f"disturbance record {self.path}: force {scaled[i].tolist()} N at time_s {float(time[i]):g} (after "
                f"disturbance.scale={scale}) exceeds {MAX_FORCE_OVER_UMAX:g} x u_max = {float(limit):g} N, beyond "
                "which the simulation is no longer meaningful (it overflows to NaN): check the unit of the force "
                "columns (N) or set disturbance.scale")
        uniform = resample_uniform(time, scaled, grid.spacing)  # [R, 3] float64
        if record_duration < grid.duration or uniform.shape[0] < grid.num_points:
            raise DisturbanceDataError(
                f"disturbance record {self.path}: it lasts {record_duration:.3f} s (time_s {float(time[0])} to "
                f"{float(time[-1])} on its last row, row {last_line}), shorter than one episode "
                f"({grid.duration:.3f} s = {grid.max_steps} steps of {grid.dt} s)"
            )
        self.uniform = uniform
        self.num_offsets = self.uniform.shape[0] - grid.num_points + 1
        self._device_cache: dict[tuple, torch.Tensor] = {}

    def _record_on(self, device, dtype) -> torch.Tensor:
        key = (str(device), dtype)
        if key not in self._device_cache:
            self._device_cache[key] = self.uniform.to(device=device, dtype=dtype)
        return self._device_cache[key]

    def sample(self, num_envs, generator, device, dtype):
        record = self._record_on(device, dtype)
        offsets = torch.randint(0, self.num_offsets, (num_envs, 1), generator=generator, device=device)
        index = offsets + torch.arange(self.grid.num_points, device=device)
        return record[index]  # [N, S, 3]


class SummedDisturbance(Disturbance):
    """Sum of independent sources (e.g. measured waves + measured turbulence)."""

    def __init__(self, grid: EpisodeGrid, u_max: torch.Tensor, sources: Sequence[Disturbance]):
        super().__init__(grid, u_max)
        if not sources:
            raise ValueError("a collected disturbance needs at least one source")
        self.sources = list(sources)

    def sample(self, num_envs, generator, device, dtype):
        table = self.sources[0].sample(num_envs, generator, device, dtype)
        for source in self.sources[1:]:
            table = table + source.sample(num_envs, generator, device, dtype)
        return table


class BiasedDisturbance(Disturbance):
    """A source plus a constant offset per episode and axis, b_i ~ U(-bias, bias) x u_max_i (drawn after the
    source, so the source's own episodes stay those of the same seed without a bias). A training option: the
    sinusoids have zero mean, and a policy that never met a steady push keeps a steady offset under one."""

    def __init__(self, grid: EpisodeGrid, u_max: torch.Tensor, source: Disturbance, bias: float):
        super().__init__(grid, u_max)
        if not 0.0 < float(bias) <= 1.0:
            raise ValueError(f"disturbance.bias must be in [0, 1] (a fraction of u_max), got {bias}")
        self.source, self.bias = source, float(bias)

    def sample(self, num_envs, generator, device, dtype):
        table = self.source.sample(num_envs, generator, device, dtype)
        offset = (2 * torch.rand(num_envs, 1, 3, generator=generator, device=device, dtype=dtype) - 1) * self.bias
        return table + offset * self.u_max.to(device, dtype)


def make_disturbance(cfg: Mapping[str, Any], grid: EpisodeGrid, u_max: torch.Tensor) -> Disturbance:
    """Build the disturbance source named by cfg.kind (the hydra group `disturbance=`), plus the optional
    constant offset `disturbance.bias` (a fraction of u_max)."""
    source = _make_source(cfg, grid, u_max)
    bias = float(cfg.get("bias", 0.0) or 0.0)
    return BiasedDisturbance(grid, u_max, source, bias) if bias != 0.0 else source


def _make_source(cfg: Mapping[str, Any], grid: EpisodeGrid, u_max: torch.Tensor) -> Disturbance:
    kind = cfg.get("kind")
    if kind == "none":
        return NoDisturbance(grid, u_max)
    if kind == "sinusoid":
        return SinusoidDisturbance(
            grid,
            u_max,
            num_components=cfg.get("num_components", 3),
            weight_range=cfg.get("weight_range", (0.2, 1.0)),
            period_range=cfg.get("period_range", (3.0, 10.0)),
            peak_ratio_range=cfg["peak_ratio_range"],
            peak_grid_dt=cfg.get("peak_grid_dt", None),
        )
    if kind == "recorded":
        path = cfg.get("path")
        if path in (None, "", "???"):
            raise ValueError("disturbance=recorded needs a file: add disturbance.path=FILE.csv (header time_s,fx_N,fy_N,fz_N)")
        return RecordedDisturbance(grid, u_max, path, cfg.get("scale", 1.0), cfg.get("remove_mean", False))
    if kind == "collected":
        sources = [
            RecordedDisturbance(grid, u_max, s["path"], s.get("scale", 1.0), s.get("remove_mean", False))
            for s in cfg["sources"]
        ]
        return SummedDisturbance(grid, u_max, sources)
    raise ValueError(f"unknown disturbance.kind {kind!r}; valid kinds: {', '.join(SOURCE_KINDS)}")
