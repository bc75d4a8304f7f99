"""Pictures of one vehicle: a 3-D view of the vehicle (its 0.8 x 0.8 x 0.25 m box) relative to its target, its
path so far, the disturbance and thrust vectors, and the distance to the target over time.

`EpisodeArtist` draws one state per call of `draw(k)` on a matplotlib figure (Agg: files and arrays only); the
replay command (dobnet_trl.replay) turns its frames into an animation, the gymnasium env's `render()` returns one
as an RGB array.
"""

from __future__ import annotations

from typing import Sequence

import matplotlib

matplotlib.use("Agg")  # files and arrays only, no display (also under a test runner without one)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# The paper's vehicle envelope (conf/env/auv.yaml: projected_area comes from it) [m].
VEHICLE_SIZE = (0.8, 0.8, 0.25)
# A force of u_max is drawn as an arrow this long [m]: the vectors stay readable beside a ~1 m path.
ARROW_AT_UMAX = 0.6

_BOX_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def _box_lines(centre: np.ndarray, size: Sequence[float]) -> np.ndarray:
    """The 12 edges of an axis-aligned box as one polyline, NaN-separated: [36, 3]."""
    half = np.asarray(size, dtype=float) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float) * half
    corners += centre
    points = []
    for a, b in _BOX_EDGES:
        points += [corners[a], corners[b], np.full(3, np.nan)]
    return np.asarray(points)


class EpisodeArtist:
    """Draws state k of one episode. Inputs, relative to the target and in SI units:

    positions [T+1, 3] (m; row 0 the initial state), disturbance and thrust [T, 3] (N; row t acts during step
    t+1, i.e. from state t), u_max [3] (N), dt (s). Frame k shows state k and the forces acting from it (the last
    frame repeats the last step's forces)."""

    def __init__(self, positions: np.ndarray, disturbance: np.ndarray, thrust: np.ndarray, u_max: Sequence[float],
                 dt: float, title: str = "", size: tuple[float, float] = (9.0, 4.5), dpi: int = 80,
                 limit: float | None = None, duration: float | None = None) -> None:
        """`limit` (m, half-width of the 3-D view) and `duration` (s, the time axis): fixed axes for an episode
        still running (the gymnasium env); by default both fit the whole episode given."""
        self.dt = float(dt)
        self._live = duration is not None  # an episode still running: the distance axis only grows
        self._ylim_set = False
        self.set_episode(positions, disturbance, thrust)
        self.scale = ARROW_AT_UMAX / np.asarray(u_max, dtype=float).mean()

        self.fig = plt.figure(figsize=size, dpi=dpi)
        grid = self.fig.add_gridspec(1, 2, width_ratios=(1.15, 1.0))
        ax = self.ax3d = self.fig.add_subplot(grid[0], projection="3d")
        # One limit for every axis (a sphere stays a sphere), wide enough for the path and the vehicle.
        lim = float(limit) if limit else max(1.0, float(np.nanmax(np.abs(self.positions))) + 0.5)
        ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim), ax.set_zlim(-lim, lim)
        ax.set_xlabel("x - x* [m]", fontsize=8), ax.set_ylabel("y - y* [m]", fontsize=8)
        ax.set_zlabel("z - z* [m]", fontsize=8)
        ax.tick_params(labelsize=6)
        ax.scatter([0], [0], [0], marker="x", color="k", s=40, label="target")
        (self._trail,) = ax.plot([], [], [], lw=0.8, color="tab:blue", alpha=0.7, label="path")
        (self._box,) = ax.plot([], [], [], lw=1.2, color="tab:blue")
        (self._d_arrow,) = ax.plot([], [], [], lw=2.0, color="tab:red", label=f"disturbance d ({ARROW_AT_UMAX} m = u_max)")
        (self._u_arrow,) = ax.plot([], [], [], lw=2.0, color="tab:green", label="thrust u")
        ax.legend(loc="upper left", fontsize=6, framealpha=0.6)

        ax2 = self.ax_dist = self.fig.add_subplot(grid[1])
        ax2.set_xlim(0, float(duration) if duration else max(self.time[-1], self.dt))
        self._fit_distance_axis()
        ax2.set_xlabel("time [s]")
        ax2.set_ylabel("distance to target [m]")
        ax2.grid(alpha=0.3)
        (self._dist_line,) = ax2.plot([], [], color="tab:blue")
        self._text = ax2.text(0.97, 0.95, "", transform=ax2.transAxes, ha="right", va="top", fontsize=8,
                              family="monospace")
        if title:
            self.fig.suptitle(title, fontsize=9)
        self.fig.tight_layout()

    def set_episode(self, positions: np.ndarray, disturbance: np.ndarray, thrust: np.ndarray) -> None:
        """Replace the episode drawn (same figure): positions [T+1, 3], disturbance and thrust [T, 3]."""
        positions = np.asarray(positions, dtype=float)
        disturbance, thrust = np.asarray(disturbance, dtype=float), np.asarray(thrust, dtype=float)
        if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) < 1:
            raise ValueError(f"positions must be [T+1, 3], got shape {positions.shape}")
        steps = len(positions) - 1
        if steps == 0:  # the start alone (an episode just reset): no force yet
            disturbance, thrust = disturbance.reshape(0, 3), thrust.reshape(0, 3)
        for name, arr in (("disturbance", disturbance), ("thrust", thrust)):
            if arr.shape != (steps, 3):
                raise ValueError(f"{name} must be [T, 3] = [{steps}, 3] for {steps + 1} positions, got {arr.shape}")
        if len(positions) < len(getattr(self, "positions", ())):
            self._ylim_set = False  # a new episode: its own distance scale
        self.positions, self.disturbance, self.thrust = positions, disturbance, thrust
        self.distance = np.linalg.norm(positions, axis=-1)
        self.time = np.arange(steps + 1) * self.dt
        if hasattr(self, "ax_dist"):
            self._fit_distance_axis()

    def _fit_distance_axis(self) -> None:
        top = max(0.1, 1.1 * float(np.nanmax(self.distance)))
        if self._live:
            top = max(top, self.ax_dist.get_ylim()[1] if self._ylim_set else 0.0)
        self.ax_dist.set_ylim(0, top)
        self._ylim_set = True

    @property
    def frames(self) -> int:
        return len(self.positions)

    def draw(self, k: int) -> None:
        """Update every artist to state k (0 <= k <= T)."""
        if not 0 <= k < self.frames:
            raise IndexError(f"frame {k} out of range 0..{self.frames - 1}")
        p = self.positions[k]
        trail = self.positions[: k + 1]
        self._trail.set_data_3d(trail[:, 0], trail[:, 1], trail[:, 2])
        box = _box_lines(p, VEHICLE_SIZE)
        self._box.set_data_3d(box[:, 0], box[:, 1], box[:, 2])
        force_row = min(k, len(self.disturbance) - 1)
        d = self.disturbance[force_row] if force_row >= 0 else np.zeros(3)
        u = self.thrust[force_row] if force_row >= 0 else np.zeros(3)
        for line, f in ((self._d_arrow, d), (self._u_arrow, u)):
            tip = p + self.scale * f
            line.set_data_3d([p[0], tip[0]], [p[1], tip[1]], [p[2], tip[2]])
        self._dist_line.set_data(self.time[: k + 1], self.distance[: k + 1])
        self._text.set_text(f"t = {self.time[k]:5.2f} s\nd = {self.distance[k]:.3f} m\n"
                            f"|d| = {np.linalg.norm(d):4.0f} N\n|u| = {np.linalg.norm(u):4.0f} N")

    def rgb(self) -> np.ndarray:
        """The figure as it is now: [H, W, 3] uint8."""
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        plt.close(self.fig)
