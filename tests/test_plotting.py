"""The figure pipeline: a figure drawn on a reused `FigurePool` figure is the fresh one."""

import io

import numpy as np
import pytest
from PIL import Image

from pdpas_jax.app._plotting import (
    DPI,
    FigurePool,
    finish_saves,
    grid,
    new_figure,
    plot_line,
    png_bytes,
    save_figure,
)


def _draw(fig, axes, k: int) -> None:
    t = np.linspace(0.0, 60.0 + 20.0 * k, 5000)
    for i, ax in enumerate(axes[:, 0]):
        plot_line(ax, t, (k + 1) * np.sin(t / (3.0 + i)) + 10.0 * k, color="tab:red", label="a")
        ax.axvspan(5.0, 9.0 + k, color="0.85", lw=0)
        ax.axhline(0.0, color="0.3", lw=0.6)
        ax.set_ylabel(f"panel {i} of figure {k}")
        grid(ax)  # kept by the pool from one figure to the next
    if k == 0:
        axes[0, 0].set_title("only the first figure has a title")
    axes[0, 0].set_xlim(t[0], t[-1])
    fig.suptitle(f"figure {k}")


def _pixels(fig, path) -> np.ndarray:
    save_figure(fig, path)
    return np.asarray(Image.open(io.BytesIO(path.read_bytes())).convert("RGB"))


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


def test_png_bytes_round_trip_opaque_and_transparent():
    rng = np.random.default_rng(3)
    for opaque in (True, False):
        rgba = rng.integers(0, 256, size=(37, 53, 4), dtype=np.uint8)
        if opaque:
            rgba[..., 3] = 255
        img = Image.open(io.BytesIO(png_bytes(rgba, 110)))
        assert img.mode == "RGBA"
        assert np.array_equal(np.asarray(img), rgba)
        assert img.info["dpi"] == pytest.approx((110, 110), abs=0.01)


def test_save_figure_writes_the_pixels_savefig_renders(tmp_path):
    fig, axes = new_figure(2)
    _draw(fig, axes, 1)
    ours = _pixels(fig, tmp_path / "ours.png")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    assert np.array_equal(ours, np.asarray(Image.open(buf).convert("RGB")))


def test_background_save_writes_the_same_file_and_reports_errors(tmp_path):
    """save_figure(background=True): the PNG thread writes the bytes a plain save writes,
    the canvas drawn on again meanwhile; finish_saves raises a failed write's error."""
    fig, axes = new_figure(2)
    _draw(fig, axes, 1)
    save_figure(fig, tmp_path / "plain.png")
    save_figure(fig, tmp_path / "background.png", background=True)
    _draw(fig, axes, 2)  # the next figure on the same canvas before the write is done
    save_figure(fig, tmp_path / "missing" / "x.png", background=True)
    with pytest.raises(FileNotFoundError):
        finish_saves()
    assert (tmp_path / "background.png").read_bytes() == (tmp_path / "plain.png").read_bytes()
    finish_saves()  # nothing left pending


def test_cached_text_draws_agg_pixels(tmp_path):
    """Text from the canvas's layout and glyph caches (every tick label, label, title and
    legend, rotated ones too, drawn twice so that the second draw is all cache hits) is
    pixel for pixel what Matplotlib's own Agg canvas draws."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig, axes = new_figure(3)
    _draw(fig, axes, 2)
    axes[1, 0].text(20.0, 3.0, "rotated 30 deg: 0123456789 σ", rotation=30.0)
    axes[2, 0].legend(loc="upper right")
    first = _pixels(fig, tmp_path / "first.png")
    again = _pixels(fig, tmp_path / "again.png")
    FigureCanvasAgg(fig)  # Matplotlib's canvas and renderer
    fig.canvas.draw()
    stock = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    assert np.array_equal(first, stock)
    assert np.array_equal(again, stock)


def test_cached_text_follows_a_changed_font_setting(tmp_path):
    """A font found through rcParams (the family "sans-serif") is looked up again when that
    setting changes: the cached canvas then draws what Agg draws with the new font."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig, axes = new_figure(2)
    _draw(fig, axes, 0)
    sans = _pixels(fig, tmp_path / "sans.png")
    with matplotlib.rc_context({"font.sans-serif": ["DejaVu Serif"]}):
        serif = _pixels(fig, tmp_path / "serif.png")
        FigureCanvasAgg(fig)
        fig.canvas.draw()
        stock = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    assert not np.array_equal(sans, serif)
    assert np.array_equal(serif, stock)


def test_warm_figures_builds_the_pool_and_changes_no_pixel(tmp_path):
    """`warm_figures` (a process's first-figure costs paid ahead) leaves the shared pool
    holding every layout, and a figure drawn on a warmed layout is the fresh figure's."""
    from pdpas_jax.app._figures import warm_figures
    from pdpas_jax.app._plotting import shared_pool

    pool = shared_pool()
    warm_figures()
    assert len(pool._figures) >= 5  # 4 and 3 panels, 3 x 3, position, plan view
    with pool.lock:
        fig, axes = pool.new(4)
        _draw(fig, axes, 1)
        warmed = _pixels(fig, tmp_path / "warmed.png")
    fresh_fig, fresh_axes = new_figure(4)
    _draw(fresh_fig, fresh_axes, 1)
    assert np.array_equal(warmed, _pixels(fresh_fig, tmp_path / "fresh.png"))
