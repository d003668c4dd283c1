"""Rendering of a Kuramoto network with matplotlib: oscillators, graph and ``r(t)``.

``"rgb_array"`` draws on an off-screen Agg canvas (no pyplot, no global state) and returns a
``uint8`` array of shape ``(H, W, 3)``; ``"human"`` draws the same figure in a pyplot window. The
figure is built once; each frame only updates the artists' data, and ``rgb_array`` frames blit:
the static parts (axes, unit circle, graph edges) are rendered once and restored, and only the
moving artists are drawn (a full redraw happens when the ``r(t)`` axis has to grow).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import numpy as np

if TYPE_CHECKING:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

__all__ = ["KuramotoRenderer", "EpisodeRenderer", "RENDER_MODES", "check_render_mode"]

RENDER_MODES = ("human", "rgb_array")


def check_render_mode(render_mode: str | None) -> None:
    """Raise ``ValueError`` unless ``render_mode`` is ``None`` or one of :data:`RENDER_MODES`."""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be one of {RENDER_MODES} or None, got {render_mode!r}")


class KuramotoRenderer:
    """Draw one network: phases on the unit circle, the coupling graph, and ``r(t)`` so far.

    Args:
        graph: the coupling graph (networkx, nodes ``0..N-1``).
        mode: ``"rgb_array"`` or ``"human"``.
        dt: the sampling period (time axis of ``r(t)``).
        horizon: expected episode length in time units (initial x-range of the ``r(t)`` panel).
        width_px: width of the image in pixels (height is a third of it).
    """

    fig: Figure | None  # None once closed

    def __init__(
        self, graph, mode: str, dt: float, horizon: float | None = None, width_px: int = 720
    ):
        if mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES} or None, got {mode!r}")
        import networkx as nx
        from matplotlib.collections import LineCollection

        self.mode = mode
        self.dt = dt
        dpi = 80
        size = (width_px / dpi, width_px / dpi / 3)
        if mode == "human":
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=size, dpi=dpi)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=size, dpi=dpi)
            FigureCanvasAgg(self.fig)
        ax_c, ax_g, ax_r = self.fig.subplots(1, 3)
        self.fig.subplots_adjust(left=0.03, right=0.98, bottom=0.15, top=0.8, wspace=0.25)
        n = graph.number_of_nodes()
        ring = np.linspace(0, 2 * np.pi, 200)
        ax_c.plot(np.cos(ring), np.sin(ring), color="0.7", lw=1)
        self._dots = ax_c.scatter(np.ones(n), np.zeros(n), s=18, c="tab:blue")
        self._arrow = ax_c.plot([0, 0], [0, 0], color="tab:red", lw=2)[0]
        for ax in (ax_c, ax_g):
            ax.set_xlim(-1.2, 1.2)
            ax.set_ylim(-1.2, 1.2)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
        ax_c.set_title("phases", fontsize=9)
        pos = nx.circular_layout(graph) if n <= 100 else nx.spring_layout(graph, seed=0)
        self._pos = np.array([pos[i] for i in range(n)])
        segs = [(self._pos[i], self._pos[j]) for i, j in graph.edges()]
        ax_g.add_collection(LineCollection(segs, colors="0.8", linewidths=0.4))
        self._nodes = ax_g.scatter(
            self._pos[:, 0],
            self._pos[:, 1],
            s=14,
            c=np.zeros(n),
            cmap="hsv",
            vmin=0,
            vmax=2 * np.pi,
        )
        ax_g.set_title("graph (colour = phase)", fontsize=9)
        (self._r_phase,) = ax_r.plot([], [], label="r(theta)")
        (self._r_freq,) = ax_r.plot([], [], label="r(x)")
        ax_r.set_ylim(0, 1.05)
        ax_r.set_xlim(0, horizon if horizon else 10 * dt)
        ax_r.set_xlabel("t", fontsize=8)
        ax_r.legend(fontsize=7, loc="lower right")
        ax_r.tick_params(labelsize=7)
        self._ax_r = ax_r
        self._title = self.fig.suptitle("", fontsize=9)
        self._moving = [
            (ax_c, self._dots),
            (ax_c, self._arrow),
            (ax_g, self._nodes),
            (ax_r, self._r_phase),
            (ax_r, self._r_freq),
        ]
        self._background = None
        if mode == "rgb_array":
            for _, artist in self._moving:
                artist.set_animated(True)
            self._title.set_animated(True)

    def draw(
        self, theta: np.ndarray, x: np.ndarray, r_phase: list[float], r_freq: list[float]
    ) -> np.ndarray | None:
        """Draw a frame; returns the ``uint8 (H, W, 3)`` image in ``rgb_array`` mode, else ``None``."""
        theta = np.asarray(theta, dtype=np.float64)
        x = np.asarray(x, dtype=np.float64)
        c, s = np.cos(theta), np.sin(theta)
        self._dots.set_offsets(np.column_stack([c, s]))
        self._arrow.set_data([0, c.mean()], [0, s.mean()])
        self._nodes.set_array(np.mod(theta, 2 * np.pi))
        t = self.dt * np.arange(len(r_phase))
        self._r_phase.set_data(t, r_phase)
        self._r_freq.set_data(t, r_freq)
        if len(t) and t[-1] > self._ax_r.get_xlim()[1]:
            self._ax_r.set_xlim(0, 1.5 * t[-1])
            self._background = None
        last = r_phase[-1] if r_phase else float("nan")
        self._title.set_text(f"t = {t[-1] if len(t) else 0:.2f}   r(theta) = {last:.4f}")
        assert self.fig is not None, "the renderer is closed"
        if self.mode == "human":
            self.fig.canvas.draw_idle()
            self._plt.pause(0.001)
            return None
        canvas = cast("FigureCanvasAgg", self.fig.canvas)  # rgb_array: the Agg canvas of __init__
        if self._background is None:
            canvas.draw()  # static parts only: the moving artists are animated
            self._background = canvas.copy_from_bbox(self.fig.bbox)
        else:
            canvas.restore_region(self._background)
        for ax, artist in self._moving:
            ax.draw_artist(artist)
        self.fig.draw_artist(self._title)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Close the window (``human``) and drop the figure."""
        if self.mode == "human":
            self._plt.close(self.fig)
        self.fig = None


class EpisodeRenderer:
    """Frames of the networks of an :class:`~kuramoto_env.episode.EpisodeCore`, for the envs' ``render``.

    The figure is built at the first frame and shared by all the networks of the core.

    Args:
        core: the episode core (with ``track_r=True`` for the ``r(t)`` panel).
        mode: ``"rgb_array"``, ``"human"`` or ``None`` (no frames: :meth:`frame` returns ``None``).
    """

    def __init__(self, core, mode: str | None) -> None:
        check_render_mode(mode)
        self.core, self.mode = core, mode
        self._figure: KuramotoRenderer | None = None

    def frame(self, index: int = 0) -> np.ndarray | None:
        """Draw network ``index`` (batch flattened); ``uint8 (H, W, 3)`` in ``rgb_array`` mode."""
        core = self.core
        if self.mode is None:
            return None
        if core.theta is None:
            raise RuntimeError("call reset() before render()")
        if self._figure is None:
            cfg = core.net.config
            self._figure = KuramotoRenderer(core.net.graph, self.mode, cfg.dt, cfg.horizon)
        n = core.net.n_agents
        theta = core.theta.detach().reshape(-1, n)[index].cpu().numpy()
        x = core.x.detach().reshape(-1, n)[index].cpu().numpy()
        return self._figure.draw(theta, x, *core.r_history(index))

    def close(self) -> None:
        """Close the window (``human``) and drop the figure."""
        if self._figure is not None:
            self._figure.close()
            self._figure = None
