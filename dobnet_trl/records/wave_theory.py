"""Linear (Airy) wave theory: dispersion, depth transfer and random-phase wave kinematics."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dobnet_trl.records.common import GRAVITY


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
