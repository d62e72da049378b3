"""Rendering of the envs: a 3D view of the fleet and the spheres, as an image or in a window.

``rgb_array`` draws on a ``matplotlib.figure.Figure`` with the Agg canvas (no window, no pyplot);
``human`` opens one pyplot window on first use and redraws it.
"""

from __future__ import annotations

import numpy as np

from auv_env.plots import COLORS

__all__ = ["close_figure", "draw_frame"]

WIDTH, HEIGHT, DPI = 640, 480, 80


def _draw(fig, state, scenario) -> None:
    fig.clear()
    ax = fig.add_subplot(projection="3d")
    x = state.pose[:, :3, 3]
    for i in range(state.pose.shape[0]):
        c = COLORS[i % len(COLORS)]
        ax.scatter(*x[i], color=c, s=30)
        ax.quiver(*x[i], *(2.0 * state.pose[i, :3, 0]), color=c, linewidth=1)  # heading b1
    u, v = np.mgrid[0 : 2 * np.pi : 16j, 0 : np.pi : 8j]
    for c, r in zip(state.obstacle_center, state.obstacle_radius, strict=True):
        ax.plot_wireframe(
            c[0] + r * np.cos(u) * np.sin(v),
            c[1] + r * np.sin(u) * np.sin(v),
            c[2] + r * np.cos(v),
            color="0.5",
            linewidth=0.4,
        )
    centre = x.mean(axis=0)
    span = max(15.0, np.abs(x - centre).max() + 5.0)
    ax.set(
        xlim=(centre[0] - span, centre[0] + span),
        ylim=(centre[1] - span, centre[1] + span),
        zlim=(centre[2] - span / 3, centre[2] + span / 3),
        xlabel="x (m)",
        ylabel="y (m)",
        zlabel="z (m)",
        title=f"{scenario.name}  t = {state.t:.1f} s",
    )


def draw_frame(state, scenario, figure=None, *, human: bool = False):
    """``(H, W, 3) uint8`` image of the state, or (``human``) the redrawn window's figure."""
    if human:
        import matplotlib.pyplot as plt

        if figure is None:
            figure = plt.figure(figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI)
        _draw(figure, state, scenario)
        figure.canvas.draw_idle()
        plt.pause(0.001)
        return figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI)
    canvas = FigureCanvasAgg(fig)
    _draw(fig, state, scenario)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def close_figure(figure) -> None:
    """Close the window ``draw_frame(..., human=True)`` opened (only that one)."""
    import matplotlib.pyplot as plt

    plt.close(figure)
