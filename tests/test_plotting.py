"""The figure pipeline: a figure drawn on a reused `FigurePool` figure is the fresh one."""

import io

import numpy as np
from PIL import Image

from pdpas_jax.app._plotting import FigurePool, new_figure, plot_line, save_figure


def _draw(fig, axes, k: int) -> None:
    t = np.linspace(0.0, 60.0 + 20.0 * k, 5000)
    for i, ax in enumerate(axes[:, 0]):
        plot_line(ax, t, (k + 1) * np.sin(t / (3.0 + i)) + 10.0 * k, color="tab:red", label="a")
        ax.axvspan(5.0, 9.0 + k, color="0.85", lw=0)
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.set_ylabel(f"panel {i} of figure {k}")
        ax.grid(True, alpha=0.4)
    if k == 0:
        axes[0, 0].set_title("only the first figure has a title")
    axes[0, 0].set_xlim(t[0], t[-1])
    fig.suptitle(f"figure {k}")


def _pixels(fig, path) -> np.ndarray:
    save_figure(fig, path)
    return np.asarray(Image.open(io.BytesIO(path.read_bytes())))


def test_pool_draws_what_a_fresh_figure_draws(tmp_path):
    pool = FigurePool()
    for k in range(3):
        fig, axes = pool.new(3)
        _draw(fig, axes, k)
        pooled = _pixels(fig, tmp_path / f"pooled{k}.png")
        fresh_fig, fresh_axes = new_figure(3)
        _draw(fresh_fig, fresh_axes, k)
        fresh = _pixels(fresh_fig, tmp_path / f"fresh{k}.png")
        assert pooled.shape == fresh.shape
        assert np.array_equal(pooled, fresh), f"figure {k} differs"
    assert pool.new(3)[0] is fig  # one Figure per layout
    assert pool.new(2)[0] is not fig
