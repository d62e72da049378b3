"""Pictures of a fleet in motion: the envs' ``render()`` and ``auv-env simulate --video``.

One :class:`FleetView` draws a top view (x-y) and a side view (x-z) on equal axes, the spheres to scale
(their outlines in each view), each AUV with its heading and a trail, and a legend. Frames update the
artists in place (no redraw of the axes), so a frame costs a few milliseconds, not a 3D redraw.
Framing: a video knows the whole run and fixes its limits once; an env's view starts around the
scenario and only ever grows, by whole steps, so that frames do not jitter. The axes are drawn once
(again only when the limits grow) and kept as a background; a frame restores it and draws the moving
artists on top (blitting), about 20-40 ms per frame instead of 150-300 for a full 3D redraw.

``rgb_array`` draws with the Agg canvas (no window, no pyplot); ``human`` opens one pyplot window,
and fails with a clear error where no display can show it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from auv_env.plots import COLORS

__all__ = ["FleetView", "check_video_path", "close_figure", "write_video"]

WIDTH, HEIGHT, DPI = 800, 480, 80
TRAIL = 200  # samples of trail behind each AUV


class FleetView:
    """A two-panel picture of ``scenario``'s fleet; :meth:`frame` draws one state.

    Args:
        scenario: the scenario (names, the fleet size).
        bounds: ``(lo (3,), hi (3,))`` inertial limits (m) to keep fixed, or ``None`` to grow them.
        figure: a figure to draw on (a pyplot window), or ``None`` for an off-screen Agg figure.
    """

    def __init__(self, scenario, bounds=None, figure=None) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.scenario = scenario
        self.fixed = bounds is not None
        if figure is None:
            figure = Figure(figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI, layout="constrained")
            FigureCanvasAgg(figure)
        self.figure = figure
        self.top, self.side = figure.subplots(1, 2, width_ratios=(2, 1))
        for ax, (a, b) in ((self.top, ("x", "y")), (self.side, ("x", "z"))):
            ax.set(xlabel=f"{a} (m)", ylabel=f"{b} (m)", aspect="equal")
            ax.grid(alpha=0.3)
        self.top.set_title("top view")
        self.side.set_title("side view")
        n = scenario.n_auvs
        self._trails, self._dots, self._heads = [], [], []
        for ax in (self.top, self.side):
            line = lambda *fmt, ax=ax, **kw: ax.plot([], [], *fmt, animated=True, **kw)[0]  # noqa: E731
            self._trails.append([line(color=_color(i), lw=1, alpha=0.6) for i in range(n)])
            self._dots.append([line("o", color=_color(i), ms=5, label=f"AUV {i + 1}") for i in range(n)])
            self._heads.append([line(color=_color(i), lw=1.5) for i in range(n)])
        self.top.legend(loc="upper left", fontsize=8, ncol=min(n, 5))
        self._background = None
        self._spheres: list = []
        self._history: list[np.ndarray] = []
        self._lo = self._hi = None
        if bounds is not None:
            self._set_limits(*bounds)
        self._time = self.figure.suptitle("", animated=True)

    def _set_limits(self, lo, hi) -> None:
        self._background = None  # the axes change: draw them again
        self._lo, self._hi = np.asarray(lo, float), np.asarray(hi, float)
        self.top.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]))
        self.side.set(xlim=(lo[0], hi[0]), ylim=(lo[2], hi[2]))

    def _grow(self, points: np.ndarray) -> None:
        """Keep ``points (M, 3)`` in view: grow the limits by whole 10 m steps, never shrink them."""
        lo, hi = points.min(axis=0) - 3.0, points.max(axis=0) + 3.0
        if self._lo is not None and (lo >= self._lo).all() and (hi <= self._hi).all():
            return
        if self._lo is not None:
            lo, hi = np.minimum(lo, self._lo), np.maximum(hi, self._hi)
        self._set_limits(np.floor(lo / 10.0) * 10.0, np.ceil(hi / 10.0) * 10.0)

    def _draw_spheres(self, centers, radii) -> None:
        from matplotlib.patches import Circle

        if len(self._spheres) != 2 * len(radii):
            for patch in self._spheres:
                patch.remove()
            self._spheres = []
            for _ in radii:
                for ax in (self.top, self.side):
                    self._spheres.append(ax.add_patch(Circle((0, 0), 1, fc="0.85", ec="0.45", animated=True)))
        for k, (c, r) in enumerate(zip(centers, radii, strict=True)):
            top, side = self._spheres[2 * k], self._spheres[2 * k + 1]
            top.set(center=(c[0], c[1]), radius=r)
            side.set(center=(c[0], c[2]), radius=r)

    def frame(self, state) -> None:
        """Draw ``state`` (a :class:`~auv_env.world.state.FleetState`)."""
        x = state.pose[:, :3, 3]
        self._history.append(x.copy())
        self._history = self._history[-TRAIL:]
        trail = np.stack(self._history)
        if not self.fixed:
            extent = [x, state.obstacle_center - state.obstacle_radius[:, None],
                      state.obstacle_center + state.obstacle_radius[:, None]]  # fmt: skip
            self._grow(np.concatenate([e.reshape(-1, 3) for e in extent]))
        self._draw_spheres(state.obstacle_center, state.obstacle_radius)
        heading = state.pose[:, :3, 0]
        for v, (a, b) in enumerate(((0, 1), (0, 2))):
            for i in range(x.shape[0]):
                self._trails[v][i].set_data(trail[:, i, a], trail[:, i, b])
                self._dots[v][i].set_data([x[i, a]], [x[i, b]])
                tip = x[i] + 2.0 * heading[i]
                self._heads[v][i].set_data([x[i, a], tip[a]], [x[i, b], tip[b]])
        self._time.set_text(f"{self.scenario.name}   t = {state.t:.1f} s")

    def _moving(self):
        yield from self._spheres
        for group in (self._trails, self._heads, self._dots):
            for artists in group:
                yield from artists
        yield self._time

    def image(self) -> np.ndarray:
        """The current picture, ``(H, W, 3) uint8``."""
        canvas = self.figure.canvas
        if self._background is None:
            canvas.draw()  # the static parts (animated artists are skipped), laid out once
            self.figure.set_layout_engine("none")
            self._background = canvas.copy_from_bbox(self.figure.bbox)
        canvas.restore_region(self._background)
        for artist in self._moving():
            self.figure.draw_artist(artist)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def show(self) -> None:
        """Update a pyplot window with the current picture."""
        self.image()
        self.figure.canvas.blit(self.figure.bbox)
        self.figure.canvas.flush_events()

    def reset(self) -> None:
        """Forget the trails (a new episode)."""
        self._history = []


def _color(i: int) -> str:
    return COLORS[i % len(COLORS)]


def human_figure():
    """A pyplot window, or ``None`` with a warning where none can be shown (the env then shows nothing:
    PettingZoo's ``render_test`` expects ``None`` from human mode, so this is not an error)."""
    import warnings

    import matplotlib
    import matplotlib.pyplot as plt

    if matplotlib.get_backend().lower() in ("agg", "pdf", "ps", "svg", "cairo", "template"):
        warnings.warn(
            f"render_mode='human' needs a display, but matplotlib's backend is {matplotlib.get_backend()!r} "
            "(no window can open), so nothing is shown; use render_mode='rgb_array', or set MPLBACKEND to "
            "an interactive backend",
            stacklevel=3,
        )
        return None
    return plt.figure(figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI, layout="constrained")


def close_figure(figure) -> None:
    """Close a window :func:`human_figure` opened (only that one)."""
    import matplotlib.pyplot as plt

    plt.close(figure)


def rollout_bounds(rollout) -> tuple[np.ndarray, np.ndarray]:
    """Fixed limits (m) that hold a whole rollout: the AUVs' paths and the spheres, with a margin."""
    x = rollout.pose[:, :, :3, 3].reshape(-1, 3)
    r = np.broadcast_to(rollout.obstacle_radius, rollout.obstacle_center.shape[:-1])[..., None]
    pts = [x, (rollout.obstacle_center - r).reshape(-1, 3), (rollout.obstacle_center + r).reshape(-1, 3)]
    pts = np.concatenate(pts)
    return pts.min(axis=0) - 3.0, pts.max(axis=0) + 3.0


def check_video_path(path) -> Path:
    """``path`` as a video path this machine can write, or a typed error, before any frame is drawn:
    ``.gif`` needs only Pillow (matplotlib's own dependency), ``.mp4`` imageio with imageio-ffmpeg."""
    import importlib.util

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ValueError(f"--video: give a .mp4 or .gif path, got {str(path)!r}")
    if suffix == ".mp4" and not all(importlib.util.find_spec(m) for m in ("imageio", "imageio_ffmpeg")):
        raise RuntimeError(f'--video {path}: writing .mp4 needs imageio-ffmpeg: pip install "auv-env[video]"')
    from auv_env.io import check_writable

    check_writable(path.parent)
    return path


def write_video(rollout, scenario, path, *, fps: int = 20, every: int = 1, progress: bool = False):
    """Write ``rollout`` as a video: ``.mp4`` (H.264 through imageio-ffmpeg: ``pip install
    "auv-env[video]"``) or ``.gif`` (Pillow). One frame per ``every`` control steps, ``fps`` per second.
    Returns the path; written to a temporary file and renamed, as every output."""
    from auv_env.io import atomic_path
    from auv_env.world.state import FleetState

    path = check_video_path(path)
    suffix = path.suffix.lower()
    if not (isinstance(fps, int) and fps >= 1 and isinstance(every, int) and every >= 1):
        raise ValueError(f"fps and every must be integers >= 1, got {fps!r} and {every!r}")
    view = FleetView(scenario, rollout_bounds(rollout))
    radius = np.asarray(rollout.obstacle_radius)
    frames = []
    indices = range(0, len(rollout.t), every)
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc="video", unit="frame")
    for s in indices:
        k = rollout.obstacle_center.shape[1]
        state = FleetState(float(rollout.t[s]), rollout.pose[s], rollout.twist[s], rollout.obstacle_center[s],
                           np.zeros((k, 3)), np.broadcast_to(radius, (k,)))  # fmt: skip
        view.frame(state)
        frames.append(view.image())
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        if suffix == ".gif":
            from PIL import Image

            images = [Image.fromarray(f) for f in frames]
            images[0].save(
                tmp, format="GIF", save_all=True, append_images=images[1:], duration=1000 / fps, loop=0
            )
        else:
            import imageio.v2 as imageio

            imageio.mimwrite(tmp, frames, format="FFMPEG", fps=fps, codec="libx264", quality=7)
    return path
