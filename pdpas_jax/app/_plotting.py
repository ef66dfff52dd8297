"""The figure pipeline shared by every PNG the application draws: the resolution, the event
styles, series decimated to what a screen shows, a new figure and its one way to disk.

Matplotlib is used through `matplotlib.figure.Figure` objects only (no pyplot, no global
backend): each figure is made at `DPI` with its own Agg canvas (`canvas_figure`), so that
``savefig`` neither switches canvases nor changes the figure's resolution, and the canvas keeps
its renderer and text-metrics cache from one figure drawn on it to the next. It is imported
where a figure is made, not with this module: the constants here are read by commands that draw
nothing, and Matplotlib's import costs most of a second.

The figures of a process are drawn on the figures of `shared_pool` (one `Figure` per layout,
emptied between figures), so that the second drop a process writes (a campaign's worker, a
replay, a benchmark) creates no axes, ticks or canvas again.
"""

from __future__ import annotations

import struct
import threading
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "DPI",
    "EVENT_STYLES",
    "MAX_POINTS",
    "minmax_indices",
    "plot_line",
    "grid_box",
    "canvas_figure",
    "new_figure",
    "FigurePool",
    "shared_pool",
    "few_ticks",
    "grid",
    "figure_legend",
    "save_figure",
    "finish_saves",
    "png_bytes",
]

#: Resolution of every PNG, dots per inch (an 11 in wide figure is 1210 px).
DPI = 110
#: Points per plotted line at most: under 2 per pixel column of the widest panel.
MAX_POINTS = 2000

#: Margins of every figure, inches: y tick labels and label at the left, the suptitle at the
#: top, the x label and a two-row figure legend at the bottom.
MARGINS_IN = {"left": 0.95, "right": 0.25, "top": 0.55, "bottom": 1.15}

#: Event key -> (label, colour, line style) of its vertical line.
EVENT_STYLES: dict[str, tuple[str, str, str]] = {
    "first_motion": ("first motion", "0.35", ":"),
    "exit": ("exit", "tab:green", "--"),
    "gps_acquired": ("GPS acquired", "tab:purple", "--"),
    "impact": ("impact", "tab:brown", "-."),
}


def minmax_indices(y: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices of the samples of ``y`` a screen needs: in each of ``max_points // 2`` equal
    bins, the sample with the smallest and the one with the largest value (in time order),
    plus the first and last sample, so that every peak of the line survives decimation.

    Args:
        y: (N,) values (NaN allowed: a bin of NaN keeps one NaN, which breaks the line there).
        max_points: the most indices returned (+2 for the ends); all of them when N is below.

    Returns:
        (M,) sorted unique int64 indices into ``y``, M <= max_points + 2.
    """
    y = np.asarray(y, dtype=np.float64)
    n = y.size
    if n <= max_points:
        return np.arange(n)
    bins = max(1, max_points // 2)
    size = -(-n // bins)
    padded = np.full(bins * size, np.nan)
    padded[:n] = y
    rows = padded.reshape(bins, size)
    nan = np.isnan(rows)
    lo = np.where(nan, np.inf, rows).argmin(axis=1)
    hi = np.where(nan, -np.inf, rows).argmax(axis=1)
    base = np.arange(bins) * size
    idx = np.concatenate([base + lo, base + hi, [0, n - 1]])
    return np.unique(idx[idx < n])


def plot_line(ax, t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS, **kw: Any):
    """``ax.plot(t, y, **kw)`` of the min/max-decimated line (`minmax_indices`)."""
    y = np.asarray(y, dtype=np.float64)
    i = minmax_indices(y, max_points)
    return ax.plot(np.asarray(t)[i], y[i], **kw)


def grid_box(size: tuple[float, float], hspace: float = 0.12, wspace: float = 0.22) -> dict:
    """``GridSpec`` keywords placing the axes inside fixed margins (inches: `MARGINS_IN`), so
    that no layout engine has to measure every tick label before the figure is drawn (that
    measuring, constrained layout's, cost more than drawing the figure itself)."""
    w, h = size
    return {
        "left": MARGINS_IN["left"] / w,
        "right": 1.0 - MARGINS_IN["right"] / w,
        "top": 1.0 - MARGINS_IN["top"] / h,
        "bottom": MARGINS_IN["bottom"] / h,
        "hspace": hspace,
        "wspace": wspace,
    }


def canvas_figure(size: tuple[float, float]) -> Figure:
    """An empty `Figure` of ``size`` inches at `DPI` with its own Agg canvas (the canvas of
    `_text_cache_classes`: Agg's, with text drawn from cached layouts and glyph bitmaps)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=DPI)
    _text_cache_classes()[1](fig)
    return fig


_CLASSES: tuple[type, type] | None = None


def _text_cache_classes() -> tuple[type, type]:
    """(renderer, canvas): Matplotlib's Agg renderer and canvas, but text drawn from caches.

    Agg lays out every string again at each draw (FreeType and HarfBuzz shaping, ~0.8 ms for a
    tick label) and renders every glyph again; a figure's ~40 tick labels, labels and legend
    entries are the same strings in figure after figure. The renderer keeps, per font and
    size, the layout of each string and, per glyph and sub-pixel phase (1/64 px, FreeType's
    grid), the glyph's bitmap rendered at that phase; a glyph placed at (X, Y) in 26.6 fixed
    point is the bitmap of phase (X mod 64, Y mod 64) shifted by whole pixels, which is what
    FreeType renders there (the outline is hinted before it is moved, and a move by whole
    pixels moves every coverage value with it): the pixels are Agg's
    (tests/test_plotting.py). It also keeps the font of each `FontProperties` (per thread,
    as Matplotlib does) and its height metrics (``Text._get_layout``'s hook); a change of
    the rcParams that find a font gives the canvas a new renderer. Math text and
    non-antialiased text go through Agg unchanged. The caches are bounded
    (`_TEXT_CACHE_MAX` entries each, emptied when full). Only on Matplotlib 3.11 (the
    private text path reproduced here); any other version gets Agg's own classes."""
    global _CLASSES
    if _CLASSES is not None:
        return _CLASSES
    import math

    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg, get_hinting_flag
    from matplotlib.ft2font import FT2Font, RenderMode

    version = tuple(int(v) for v in matplotlib.__version__.split(".")[:2] if v.isdigit())
    if version != _TEXT_CACHE_MATPLOTLIB or not hasattr(FT2Font, "_layout"):
        # the caches reproduce this version's private text path; any other draws as Agg does
        _CLASSES = (RendererAgg, FigureCanvasAgg)
        return _CLASSES

    class CachedTextRenderer(RendererAgg):
        def __init__(self, width, height, dpi):
            super().__init__(width, height, dpi)
            self._layouts: dict = {}
            self._glyphs: dict = {}
            self._fonts: dict = {}
            self._heights: dict = {}
            self._settings = _font_settings()

        def _get_font_height_metrics(self, font_prop):
            """``Text._get_layout``'s font ascent, descent and line gap (its hook for
            backends), computed as it does, once per font and size instead of per text."""
            key = hash(font_prop)
            hit = self._heights.get(key)
            if hit is None:
                hit = _font_height_metrics(font_prop, self.dpi)
                if len(self._heights) > _TEXT_CACHE_MAX:
                    self._heights.clear()
                self._heights[key] = hit
            return hit

        def _prepare_font(self, font_prop):
            # per thread, as Matplotlib's get_font: an FT2Font is not shared between threads
            key = (hash(font_prop), threading.get_ident())
            hit = self._fonts.get(key)
            if hit is None or hit[0] != font_prop:
                font = super()._prepare_font(font_prop)
                if len(self._fonts) > _TEXT_CACHE_MAX:
                    self._fonts.clear()
                self._fonts[key] = (font_prop.copy(), font)
                return font
            font = hit[1]
            font.clear()
            font.set_size(font_prop.get_size_in_points(), self.dpi)
            return font

        def draw_text(self, gc, x, y, s, prop, angle, ismath=False, mtext=None):
            if ismath or not gc.get_antialiased():
                return super().draw_text(gc, x, y, s, prop, angle, ismath, mtext)
            font = self._prepare_font(prop)
            features = mtext.get_fontfeatures() if mtext is not None else None
            language = mtext.get_language() if mtext is not None else None
            size = prop.get_size_in_points()
            key = (font, size, s, features, language)
            items = self._layouts.get(key)
            if items is None:
                items = [
                    (it.ft_object, it.glyph_index, it.x, it.y)
                    for it in font._layout(
                        s, flags=get_hinting_flag(), features=features, language=language
                    )
                ]
                if len(self._layouts) > _TEXT_CACHE_MAX:
                    self._layouts.clear()
                self._layouts[key] = items
            self._cached_glyphs(gc, x, y, angle, size, items)

        def _cached_glyphs(self, gc, x, y, angle, size, items):
            """Agg's ``_draw_text_glyphs_and_boxes`` for unslanted glyphs and no boxes, with
            the glyph bitmaps cached per sub-pixel phase."""
            cos = math.cos(math.radians(angle))
            sin = math.sin(math.radians(angle))
            flags = get_hinting_flag()
            matrix = None
            height = self.height
            draw_image = self._renderer.draw_text_image
            glyphs = self._glyphs
            for font, index, dx, dy in items:
                gx = round(0x40 * (x + dx * cos - dy * sin))
                gy = round(0x40 * (height - y + dx * sin + dy * cos))
                key = (font, size, index, angle, gx & 63, gy & 63)
                hit = glyphs.get(key)
                if hit is None:
                    if matrix is None:
                        matrix = (0x10000 * np.array([[cos, -sin], [sin, cos]])).round()
                        matrix = matrix.astype(int)
                    font.set_size(size, self.dpi)
                    font._set_transform(matrix, [gx & 63, gy & 63])
                    bitmap = font._render_glyph(index, flags, RenderMode.NORMAL)
                    hit = (np.array(bitmap.buffer), bitmap.left, bitmap.top)
                    if len(glyphs) > _TEXT_CACHE_MAX:
                        glyphs.clear()
                    glyphs[key] = hit
                buffer, left, top = hit
                top += gy >> 6
                draw_image(buffer, left + (gx >> 6), int(height) - top + buffer.shape[0], 0, gc)

    class CachedTextCanvas(FigureCanvasAgg):
        def get_renderer(self):
            w, h = self.get_width_height(physical=True)
            key = w, h, self.figure.dpi
            if self._lastKey != key:
                self.renderer = CachedTextRenderer(w, h, self.figure.dpi)
                self._lastKey = key
            return self.renderer

        def draw(self):
            if self._lastKey is not None and self.renderer._settings != _font_settings():
                self._lastKey = None  # a font found by family may have changed: new caches
            super().draw()

    _CLASSES = (CachedTextRenderer, CachedTextCanvas)
    return _CLASSES


def _font_settings() -> tuple:
    """The rcParams through which a `FontProperties` finds its font file: a canvas whose
    renderer was made under other settings makes a new one (checked once per draw; the
    text metrics Matplotlib caches per renderer go with it)."""
    import matplotlib

    rc = matplotlib.rcParams
    keys = ("font.family", "font.sans-serif", "font.serif", "font.monospace", "font.cursive",
            "font.fantasy", "text.hinting", "text.hinting_factor")  # fmt: skip
    return tuple(str(rc[k]) for k in keys)


def _font_height_metrics(font_prop, dpi: float) -> tuple:
    """(ascent, descent, line gap) in pixels of ``font_prop``'s font at ``dpi`` from its
    OS/2, else hhea, table (Matplotlib 3.11's ``Text._get_layout``); Nones without them."""
    from matplotlib.font_manager import fontManager, get_font

    font = get_font(fontManager._find_fonts_by_props(font_prop))
    for table_name, gap_key, ascent_key, descent_key in (
        ("OS/2", "sTypoLineGap", "sTypoAscender", "sTypoDescender"),
        ("hhea", "lineGap", "ascent", "descent"),
    ):
        table = font.get_sfnt_table(table_name)
        if table is None:
            continue
        fontsize = font_prop.get_size_in_points()
        units_per_em = font.get_sfnt_table("head")["unitsPerEm"]
        scale = 1 / units_per_em * fontsize * dpi / 72
        return (table[ascent_key] * scale, -table[descent_key] * scale, table[gap_key] * scale)
    return (None, None, None)


#: The Matplotlib version (major, minor) whose Agg text path the caches reproduce.
_TEXT_CACHE_MATPLOTLIB = (3, 11)
#: Entries of each text cache of a `canvas_figure` renderer before it is emptied.
_TEXT_CACHE_MAX = 20000


def new_figure(
    nrows: int,
    ncols: int = 1,
    size: tuple[float, float] = (11.0, 8.5),
    sharex: bool = True,
    hspace: float = 0.12,
    wspace: float = 0.22,
) -> tuple[Figure, np.ndarray]:
    """A figure of ``size`` inches with an (nrows, ncols) array of axes in fixed margins
    (`grid_box`); ``hspace`` / ``wspace`` are fractions of the mean axes height / width."""
    fig = canvas_figure(size)
    axes = fig.subplots(
        nrows, ncols, sharex=sharex, squeeze=False, gridspec_kw=grid_box(size, hspace, wspace)
    )
    for ax in axes.ravel():
        few_ticks(ax)
    return fig, axes


class FigurePool:
    """Figures of one layout drawn one after the other on the same `Figure` and axes.

    Most of the time of a fresh figure goes into matplotlib's axes and tick objects (each tick
    is two lines, a grid line and two labels, created with a deep copy of its marker style);
    the figures of one drop share a few layouts (the 4-panel velocity and error figures, the
    3-panel Euler ones, the 3x3 uncertainty ones). `new` hands back the figure of that layout
    emptied of what the previous one drew (its lines, spans, texts, legends, labels and data
    limits: what `Axes.clear` resets, but the axes, their locators and tick objects are kept,
    and a grid drawn with `grid`, which every figure of the pool draws), so that the next
    figure only moves the ticks it already has. The PNG is the one a fresh figure draws
    (tests/test_plotting.py compares the pixels).
    """

    def __init__(self) -> None:
        self._figures: dict[tuple, tuple[Figure, Any]] = {}
        #: held while a figure of this pool is drawn and saved (figures are not thread-safe)
        self.lock = threading.RLock()

    def new(
        self,
        nrows: int,
        ncols: int = 1,
        size: tuple[float, float] = (11.0, 8.5),
        sharex: bool = True,
        hspace: float = 0.12,
        wspace: float = 0.22,
    ) -> tuple[Figure, np.ndarray]:
        """`new_figure`'s figure and axes, reused (emptied) when this layout was drawn before."""
        key = (nrows, ncols, tuple(size), sharex, hspace, wspace)
        return self.layout(key, lambda: new_figure(nrows, ncols, size, sharex, hspace, wspace))

    def layout(self, key: tuple, build: Callable[[], tuple[Figure, Any]]) -> tuple[Figure, Any]:
        """The figure and axes ``build()`` makes (once per ``key``), emptied for a new figure.

        ``key`` names the layout (``build`` must always make the same one for it); the axes
        come back as ``build`` returned them."""
        if key not in self._figures:
            self._figures[key] = build()
            return self._figures[key]
        fig, axes = self._figures[key]
        _empty(fig)
        return fig, axes


_SHARED = FigurePool()


def shared_pool() -> FigurePool:
    """The process's `FigurePool` (hold its ``lock`` while drawing on its figures)."""
    return _SHARED


def _empty(fig: Figure) -> None:
    """Remove what was drawn on ``fig`` and reset what `Axes.clear` resets for it (data limits,
    autoscaling, labels, title, prop cycle), keeping the axes and their tick objects."""
    from matplotlib.transforms import Bbox

    for leg in list(fig.legends):
        leg.remove()
    if fig._suptitle is not None:
        fig._suptitle.remove()
        fig._suptitle = None
    for ax in fig.axes:
        for artist in [*ax.lines, *ax.collections, *ax.patches, *ax.texts, *ax.images]:
            artist.remove()
        if ax.legend_ is not None:
            ax.legend_.remove()
        ax.dataLim.set_points(Bbox.null().get_points())
        ax.ignore_existing_data_limits = True
        ax.set_autoscale_on(True)
        ax.set_prop_cycle(None)
        ax.set_title("")
        ax.set_xlabel("")
        ax.set_ylabel("")
        if getattr(ax, "_pdpas_grid", None) is None:
            ax.grid(False)  # a grid drawn with `grid` stays (every figure of the pool has it)
        ax._request_autoscale_view()


def grid(ax, alpha: float = 0.4) -> None:
    """``ax.grid(True, alpha=alpha)``, once per axes: `FigurePool` keeps it on a pooled axes
    (a grid's keywords go to every tick of both axes, in each figure again otherwise)."""
    if getattr(ax, "_pdpas_grid", None) == alpha:
        return
    ax.grid(True, alpha=alpha)
    ax._pdpas_grid = alpha


def few_ticks(ax) -> None:
    """At most 8 major ticks on x and 5 on y: enough to read a panel, and each tick costs
    several artists to create and draw; the tick-label boxes measured once per draw of each
    axis (`_measure_ticks_once`)."""
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(8))
    ax.yaxis.set_major_locator(MaxNLocator(5))
    for axis in (ax.xaxis, ax.yaxis):
        _measure_ticks_once(axis)


def _measure_ticks_once(axis) -> None:
    """Hand the tick-label boxes `Axis.draw` has just measured to the label placement of
    the same draw, which measures them again (Matplotlib 3.11's ``_update_label_position``
    asks ``_get_tick_boxes_siblings``, which updates the ticks and measures each label of
    the axis and of the axes aligned with it: with no `Figure.align_labels`, the axis alone).
    The same boxes, so the same pixels; any other case (aligned labels, another version, a
    call outside a draw) is Matplotlib's own."""
    if _text_cache_classes()[0].__name__ != "CachedTextRenderer":
        return  # not the Matplotlib version these private methods were read from
    measure = axis._get_ticklabel_bboxes
    siblings = type(axis)._get_tick_boxes_siblings
    last: list = [None]

    def boxes(ticks, renderer):
        out = measure(ticks, renderer)
        last[0] = (renderer, out)
        return out

    def boxes_of_siblings(renderer):
        memo, last[0] = last[0], None
        groups = axis.get_figure(root=False)._align_label_groups.get(axis._get_axis_name())
        if memo is not None and memo[0] is renderer and groups is not None:
            if list(groups.get_siblings(axis.axes)) == [axis.axes]:
                return memo[1]
        return siblings(axis, renderer)

    axis._get_ticklabel_bboxes = boxes
    axis._get_tick_boxes_siblings = boxes_of_siblings


def figure_legend(fig: Figure, handles: list, labels: list[str]) -> None:
    """One legend for the whole figure, centred in its bottom margin (at most 7 columns)."""
    fig.legend(
        handles,
        labels,
        loc="lower center",
        bbox_to_anchor=(0.5, 0.005),
        ncol=min(len(labels), 7),
        fontsize=9,
        frameon=False,
    )


def save_figure(fig: Figure, path: str | Path, background: bool = False) -> Path:
    """Render ``fig`` with Agg at `DPI` and write it to ``path`` as PNG (`png_bytes`).

    A figure of `canvas_figure` (Agg canvas, made at `DPI`) is drawn on its own canvas, which
    keeps its renderer between figures; any other goes through ``Figure.savefig``.
    ``background``: the image is deflated and written by the process's PNG thread
    (`finish_saves` waits for it): zlib and the file write release the GIL, so they run
    beside the drawing of the next figure instead of after it (the bytes are the same)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    path = Path(path)
    canvas = fig.canvas
    if not isinstance(canvas, FigureCanvasAgg) or fig.dpi != DPI:
        fig.savefig(path, dpi=DPI, pil_kwargs={"compress_level": 1})
        return path
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    if not background:
        path.write_bytes(png_bytes(rgba, DPI))
        return path
    raw = _up_filtered(rgba)  # a new array: the canvas may be drawn on again at once
    job = _png_thread().submit(_write_png, path, raw, rgba.shape[1], rgba.shape[0], DPI)
    with _PENDING_LOCK:
        _PENDING.append(job)
    return path


_PNG_THREAD = None
_PENDING: list = []
_PENDING_LOCK = threading.Lock()


def _png_thread():
    global _PNG_THREAD
    with _PENDING_LOCK:
        if _PNG_THREAD is None:
            from concurrent.futures import ThreadPoolExecutor

            _PNG_THREAD = ThreadPoolExecutor(1, thread_name_prefix="pdpas-png")
        return _PNG_THREAD


def finish_saves() -> None:
    """Wait until every PNG `save_figure` (``background=True``) handed to the PNG thread is
    on disk; raises the first error of one that failed (after waiting for all)."""
    with _PENDING_LOCK:
        jobs = list(_PENDING)
        _PENDING.clear()
    errors = [job.exception() for job in jobs]
    for e in errors:
        if e is not None:
            raise e


def _write_png(path: Path, raw: np.ndarray, w: int, h: int, dpi: float) -> None:
    path.write_bytes(_png_file(raw, w, h, dpi))


def png_bytes(rgba: np.ndarray, dpi: float) -> bytes:
    """A PNG file of an (H, W, 4) uint8 image, RGBA (Agg's buffer as it is), each row with
    the PNG "up" filter, deflated at zlib level 1, and the resolution in a ``pHYs`` chunk.

    Pillow's encoder (what ``savefig`` uses) chooses a filter per row by trying all five;
    on a figure (white, a few thin lines) the "up" filter alone gives as small a file at
    less than half the time (the pixels are the same). The alpha channel is kept rather
    than the RGB bytes gathered out of the RGBA buffer: that strided copy cost more than
    deflating the extra bytes (constant alpha: zero after the filter), 0.47 -> 0.29 s for a
    drop's 9 figures, for files ~11 % larger.
    """
    h, w = rgba.shape[:2]
    return _png_file(_up_filtered(rgba), w, h, dpi)


def _up_filtered(rgba: np.ndarray) -> np.ndarray:
    """The (H, 4 W + 1) rows of PNG's image data: filter byte 2 ("up"), then each byte
    minus the one above it (mod 256)."""
    h, w = rgba.shape[:2]
    rows = np.ascontiguousarray(rgba, dtype=np.uint8).reshape(h, w * 4)
    raw = np.empty((h, w * 4 + 1), np.uint8)
    raw[:, 0] = 2  # filter "up": each byte minus the one above it (mod 256)
    raw[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=raw[1:, 1:])
    return raw


def _png_file(raw: np.ndarray, w: int, h: int, dpi: float) -> bytes:
    """The PNG file of `_up_filtered` rows of a (h, w) RGBA image: deflated at zlib level 1,
    the resolution in a ``pHYs`` chunk."""
    ppm = round(dpi / 0.0254)

    def chunk(tag: bytes, body) -> list:
        crc = zlib.crc32(body, zlib.crc32(tag))
        return [struct.pack(">I", len(body)), tag, body, struct.pack(">I", crc)]

    return b"".join(
        [
            b"\x89PNG\r\n\x1a\n",
            *chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)),
            *chunk(b"pHYs", struct.pack(">IIB", ppm, ppm, 1)),
            *chunk(b"IDAT", zlib.compress(raw, 1)),
            *chunk(b"IEND", b""),
        ]
    )
