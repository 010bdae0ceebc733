"""Headless pictures of a registered scene (matplotlib, Agg): a top view and a perspective view.

Both draw the scan in grey (darker = higher), each instance's model as surface points in
its own colour (``plugins.export.common.instance_colors``) with its name, and, where ground
truth is known, the ground-truth instances nobody found (misses) as red points with a red
dashed ring, and the predictions that match no ground truth (false positives) with a red
ring and a red "FP" label. Coordinates are drawn relative to a display origin (the scan's
origin), so georeferenced scans do not print seven-digit tick labels.

The perspective view is a projection of its own rather than mplot3d: all points are depth
sorted and drawn from far to near (painter's algorithm), so near surfaces hide far ones, which
mplot3d does not do across collections.

Points are not matplotlib scatter markers: Agg draws a scatter marker by marker (seconds per
100 000 points). They are splatted as round dots into an RGB image the size of the axes in
pixels (``_splat``, vectorised over points) and that image is drawn into those pixels as it is
(no resampling: it already has the axes' resolution); labels, rings, axes and legend are
matplotlib's.
"""

from __future__ import annotations

import functools
import io
from dataclasses import dataclass

import numpy as np

# matplotlib is imported where a picture is drawn, so that listing stages or --help does not
# load it. The object-oriented API, not pyplot: a Figure renders with Agg (headless) by itself,
# and importing the stages changes no global matplotlib state (a user's notebook backend stays).

from .common import ERROR_COLOR


INSTANCE, FALSE_POSITIVE, MISS = "instance", "false_positive", "miss"


@dataclass(frozen=True, eq=False)
class Marked:
    """One thing drawn in colour: a registered instance or a missed ground-truth instance.

    points: (M, 3) float64 world points (model surface samples at its pose), metres.
    label:  text drawn next to it.
    color:  RGB in [0, 1].
    kind:   INSTANCE, FALSE_POSITIVE (an instance matching no ground truth) or MISS; the
            last two are circled in red.
    """

    points: np.ndarray
    label: str
    color: tuple[float, float, float]
    kind: str = INSTANCE

    @property
    def ring(self) -> bool:
        return self.kind != INSTANCE


@dataclass(frozen=True)
class Drawing:
    """Everything a picture shows. scan: (N, 3) float64 world points (already subsampled);
    origin: (3,) display origin subtracted from every coordinate; title: the figure title."""

    scan: np.ndarray
    instances: list[Marked]
    misses: list[Marked]
    origin: np.ndarray
    title: str


def _figure(width_in: float, height_in: float, dpi: int) -> tuple[Figure, object]:
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width_in, height_in), dpi=dpi, layout="constrained")
    return figure, figure.subplots()


def _png(figure: Figure) -> bytes:
    buffer = io.BytesIO()
    # No "Software" stamp: PNGs are byte-identical between runs and matplotlib versions' metadata.
    figure.savefig(buffer, format="png", metadata={"Software": None})
    return buffer.getvalue()


def _grey(z: np.ndarray, low: float, high: float) -> np.ndarray:
    """(N, 3) grey levels: light floor (0.72) to dark tops (0.2), clipped to [low, high]."""
    span = max(high - low, 1e-9)
    level = 0.72 - 0.52 * np.clip((z - low) / span, 0.0, 1.0)
    return np.repeat(level[:, None], 3, axis=1)


def _height_range(drawing: Drawing) -> tuple[float, float]:
    z = drawing.scan[:, 2] if len(drawing.scan) else np.concatenate(
        [m.points[:, 2] for m in drawing.instances + drawing.misses] or [np.zeros(1)])
    return float(np.percentile(z, 1)), float(np.percentile(z, 99))


def marker_diameter(count: int, area_px: float, fill: float = 0.7) -> float:
    """Dot diameter (pixels) for ``count`` points spread over ``area_px`` pixels.

    A dot about ``fill`` times the mean spacing between points: a dense scan stays fine
    grained, a sparse one (a coarse test cloud, a thinned scan) does not vanish; 1 to 5 px.
    """
    spacing = np.sqrt(area_px / max(count, 1))
    return float(np.clip(fill * spacing, 1.0, 5.0))


def _splat(shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray, diameters: np.ndarray,
           count_layers: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """((H, W) int64, (H, W) int64 or None): per pixel the index of the last of N dots drawn over
    it (-1 where none is) and, with ``count_layers``, how many dots cover it.

    rows / cols: (N,) float pixel positions of the dots' centres (pixel (i, j) spans [i, i + 1) x
    [j, j + 1)), in drawing order (a later dot covers an earlier one, as markers painted in that
    order would); diameters: (N,) float pixels. A dot covers its own pixel and every pixel whose
    centre lies within its radius, so it inks about its area, as an antialiased marker does.
    Dots of one size (half-pixel steps) share their candidate offsets: one vectorised pass per
    distinct size and offset.
    """
    height, width = shape
    winner = np.full(height * width, -1, np.int64)
    if len(rows) == 0 or height <= 0 or width <= 0:
        return winner.reshape(shape), np.zeros(shape, np.int64) if count_layers else None
    rows, cols = np.asarray(rows, np.float64), np.asarray(cols, np.float64)
    base_rows, base_cols = np.floor(rows).astype(np.int64), np.floor(cols).astype(np.int64)
    sizes = np.round(np.asarray(diameters, np.float64) * 2) / 2
    order = np.arange(len(rows))
    pixels, dots = [], []
    for size in np.unique(sizes):
        members = order[sizes == size]
        radius = 0.5 * float(size)
        reach = int(np.ceil(radius + 0.5))
        member_rows, member_cols = rows[members], cols[members]
        member_base_rows, member_base_cols = base_rows[members], base_cols[members]
        for d_row in range(-reach, reach + 1):
            for d_col in range(-reach, reach + 1):
                # A dot lies inside its own pixel, so the centre of the pixel d away is at least
                # |d| - 1/2 from it on each axis: offsets beyond the radius cover nothing (radii and
                # these bounds are multiples of 1/4, far apart compared with rounding).
                nearest = max(abs(d_row) - 0.5, 0.0) ** 2 + max(abs(d_col) - 0.5, 0.0) ** 2
                if nearest > radius**2 and (d_row or d_col):
                    continue
                r, c = member_base_rows + d_row, member_base_cols + d_col
                covered = (r + 0.5 - member_rows) ** 2 + (c + 0.5 - member_cols) ** 2 <= radius**2
                if d_row == 0 and d_col == 0:
                    covered[:] = True
                covered &= (r >= 0) & (r < height) & (c >= 0) & (c < width)
                pixels.append(r[covered] * width + c[covered])
                dots.append(members[covered])
    pixels = np.concatenate(pixels)
    np.maximum.at(winner, pixels, np.concatenate(dots))
    layers = np.bincount(pixels, minlength=height * width).reshape(shape) if count_layers else None
    return winner.reshape(shape), layers


class _Canvas:
    """The pixels of ``axes``: an (H, W, 3) float RGB image (white) over its data limits, filled
    by ``paint`` and shown once by ``show``. Built after the layout is final, so the image has
    the axes' own pixel size and is drawn 1:1; the figure's layout is fixed from then on."""

    def __init__(self, figure, axes) -> None:
        # The constrained layout once, then fixed: an image inside the limits changes no margin, and
        # savefig would lay out again (a fraction of a second per picture).
        figure.get_layout_engine().execute(figure)
        figure.set_layout_engine("none")
        axes.apply_aspect()
        box = axes.get_window_extent()
        self.axes = axes
        # The whole pixels an image over the axes covers (matplotlib's rounding of its box, as
        # AxesImage does): the image is exactly these pixels, so it is drawn without resampling.
        self.left, self.bottom = int(np.floor(box.x0 + 0.5)), int(np.ceil(box.y0 - 0.5 - 1e-8))
        right, top = int(np.floor(box.x1 + 0.5 + 1e-8)), int(np.ceil(box.y1 - 0.5))
        self.width, self.height = max(right - self.left, 1), max(top - self.bottom, 1)
        self.xlim, self.ylim = axes.get_xlim(), axes.get_ylim()
        self.image = np.ones((self.height, self.width, 3))
        self.covered = np.zeros((self.height, self.width), bool)  # unpainted pixels stay see-through (grid)

    def pixel(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) float pixel positions of data points (row 0 at the top)."""
        (x0, x1), (y0, y1) = self.xlim, self.ylim
        return (y1 - y) / (y1 - y0) * self.height, (x - x0) / (x1 - x0) * self.width

    def paint(self, x: np.ndarray, y: np.ndarray, colors: np.ndarray, diameters, alphas=1.0,
              under: np.ndarray | None = None) -> None:
        """Dots at data (x, y) (N,) in drawing order, RGB ``colors`` (N, 3), ``diameters`` (N,) or
        one value in pixels, ``alphas`` (N,) or one value, blended over the image as it is (or
        over ``under`` (H, W, 3) where given). k translucent dots on one pixel blend as k layers
        of the top one's colour (exact for a one-colour set, as stacked markers of alpha a give
        1 - (1 - a)^k)."""
        count = len(x)
        rows, cols = self.pixel(np.asarray(x, np.float64), np.asarray(y, np.float64))
        alphas = np.broadcast_to(np.asarray(alphas, np.float64), (count,))
        translucent = bool((alphas < 1.0).any())
        winner, layers = _splat((self.height, self.width), rows, cols, np.broadcast_to(diameters, (count,)),
                                translucent)
        hit = winner >= 0
        top = winner[hit]
        alpha = alphas[top]
        if translucent:
            alpha = 1.0 - (1.0 - alpha) ** layers[hit]
        alpha = alpha[:, None]
        below = (self.image if under is None else under)[hit]
        self.image[hit] = alpha * np.asarray(colors, np.float64).reshape(-1, 3)[top] + (1 - alpha) * below
        self.covered |= hit

    def show(self) -> None:
        # 8-bit RGBA as matplotlib would make of the float image ((x * 255) truncated), drawn 1:1
        # into its pixels: imshow's resampling of an image already at the axes' resolution cost
        # about a third of a picture. Above the grid (0.5), below rings and labels (1 and up).
        rgba = np.empty((self.height, self.width, 4), np.uint8)
        rgba[..., :3] = (self.image * 255).astype(np.uint8)
        rgba[..., 3] = np.where(self.covered, 255, 0)
        rgba[~self.covered, :3] = 0
        self.axes.add_artist(_pixels_class()(rgba, self.left, self.bottom, zorder=0.9))
        self.axes.set_xlim(self.xlim)
        self.axes.set_ylim(self.ylim)


@functools.cache
def _pixels_class():
    """The artist of a canvas's pixels (defined on first use: matplotlib is imported where a picture is drawn)."""
    from matplotlib.artist import Artist

    class Pixels(Artist):
        """An (H, W, 4) uint8 RGBA image (row 0 at the top) drawn unscaled with its lower-left corner
        at display pixel (left, bottom), clipped to the axes."""

        def __init__(self, rgba: np.ndarray, left: int, bottom: int, zorder: float) -> None:
            super().__init__()
            self.rgba, self.left, self.bottom = rgba, left, bottom
            self.set_zorder(zorder)

        def draw(self, renderer) -> None:
            if not self.get_visible():
                return
            gc = renderer.new_gc()
            self._set_gc_clip(gc)
            renderer.draw_image(gc, self.left, self.bottom, self.rgba[::-1])
            gc.restore()
            self.stale = False

    return Pixels


def view_box(drawing: Drawing) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) (3,) world corners of what a picture frames: the scan's 0.5-99.5 % box
    (a scan's stray far points would shrink the cell to a dot) grown to hold every marked
    instance completely."""
    marked = [m.points for m in drawing.instances + drawing.misses if len(m.points)]
    boxes = []
    if len(drawing.scan):
        boxes += [np.percentile(drawing.scan, 0.5, axis=0), np.percentile(drawing.scan, 99.5, axis=0)]
    boxes += [p.min(axis=0) for p in marked] + [p.max(axis=0) for p in marked]
    if not boxes:
        return drawing.origin - 1.0, drawing.origin + 1.0
    stacked = np.stack(boxes)
    return stacked.min(axis=0), stacked.max(axis=0)


def _inside(points: np.ndarray, low: np.ndarray, high: np.ndarray, grow: float) -> np.ndarray:
    return np.all((points >= low - grow) & (points <= high + grow), axis=1)


def _stagger(anchors: np.ndarray, near: np.ndarray, step: float = 16.0) -> np.ndarray:
    """(K,) extra label offsets in points: each label moves up one ``step`` per earlier label
    whose anchor lies within ``near`` (2,) of its own, so close instances stay legible."""
    if len(anchors) == 0:
        return np.zeros(0)
    close = np.all(np.abs(anchors[:, None] - anchors[None]) < near, axis=2)
    return step * np.tril(close, k=-1).sum(axis=1)


def _legend_handles(drawing: Drawing) -> list:
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], ls="", marker="o", ms=5, color="0.55", label="scan (darker = higher)")]
    if drawing.instances:
        handles.append(Line2D([], [], ls="", marker="o", ms=5, color=drawing.instances[0].color,
                              label="registered instance (one colour each)"))
    if drawing.misses:
        handles.append(Line2D([], [], ls="--", marker="o", ms=5, color=ERROR_COLOR, mfc=ERROR_COLOR,
                              label="missed ground truth"))
    if any(m.ring for m in drawing.instances):
        handles.append(Line2D([], [], ls="-", color=ERROR_COLOR, label="false positive (FP)"))
    return handles


def top_view_png(drawing: Drawing, dpi: int = 120) -> bytes:
    """Top view (looking down -z), equal axes in metres relative to ``drawing.origin``."""
    marked = drawing.instances + drawing.misses
    box_low, box_high = view_box(drawing)
    low, high = (box_low - drawing.origin)[:2], (box_high - drawing.origin)[:2]
    width = np.maximum(high - low, 1.0)
    # 10 inches along the longer side; the shorter one follows the scene's aspect (>= 5 in).
    scale = 10.0 / width.max()
    figure, axes = _figure(max(5.0, width[0] * scale) + 0.6, max(5.0, width[1] * scale) + 1.2, dpi)
    z_low, z_high = _height_range(drawing)
    centers = np.array([0.5 * (m.points[:, :2].min(axis=0) + m.points[:, :2].max(axis=0)) for m in marked]
                       ).reshape(-1, 2) - drawing.origin[:2]
    lift = _stagger(centers, 0.08 * width)
    for item, extra in zip(marked, lift):
        points = item.points - drawing.origin
        center = 0.5 * (points[:, :2].min(axis=0) + points[:, :2].max(axis=0))
        radius = 0.5 * float(np.linalg.norm(points[:, :2].max(axis=0) - points[:, :2].min(axis=0))) + 0.1
        if item.ring:
            from matplotlib.patches import Circle

            axes.add_patch(Circle(center, radius, fill=False, lw=1.6, color=ERROR_COLOR,
                                  ls="--" if item.kind == MISS else "-"))
        text_color = ERROR_COLOR if item.ring else "black"
        axes.annotate(item.label, xy=(center[0] + radius * 0.7, center[1] + radius * 0.7), xytext=(4, 4 + extra),
                      textcoords="offset points", fontsize=9, color=text_color, fontweight="bold",
                      bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": _edge(item),
                            "lw": 1.6 if item.ring else 1.2, "alpha": 0.9})
    if not len(drawing.scan) and not marked:
        axes.text(0.5, 0.5, "empty scan, no instance", ha="center", va="center", transform=axes.transAxes)
    axes.set_aspect("equal")
    margin = 0.04 * width.max()
    axes.set_xlim(low[0] - margin, high[0] + margin)
    axes.set_ylim(low[1] - margin, high[1] + margin)
    axes.set_xlabel(_axis_label("x", drawing.origin[0]))
    axes.set_ylabel(_axis_label("y", drawing.origin[1]))
    axes.grid(True, lw=0.3, color="0.85")
    axes.set_axisbelow(True)
    axes.set_title(drawing.title, fontsize=11)
    # "outside": constrained layout makes room for the legend below the axes.
    figure.legend(handles=_legend_handles(drawing), loc="outside lower center", ncol=4, fontsize=8, frameon=False)

    canvas = _Canvas(figure, axes)
    if len(drawing.scan):
        scan = drawing.scan - drawing.origin
        order = np.argsort(scan[:, 2], kind="stable")  # higher points drawn last: what a top view sees
        # Points that fall inside the frame set the density (the frame ignores stray ones).
        inside = int(_inside(scan[:, :2], low, high, 0.0).sum())
        diameter = marker_diameter(inside, float(np.prod(figure.get_size_inches())) * dpi * dpi * 0.7)
        canvas.paint(scan[order, 0], scan[order, 1], _grey(scan[order, 2] + drawing.origin[2], z_low, z_high),
                     diameter)
    pixels_per_m = canvas.width / (canvas.xlim[1] - canvas.xlim[0])
    for item in marked:
        points = item.points - drawing.origin
        order = np.argsort(points[:, 2], kind="stable")
        # Dots sized to the model's footprint in pixels so that it reads as one solid shape.
        footprint_px = float(np.prod(np.ptp(points[:, :2], axis=0) + 0.01)) * pixels_per_m ** 2
        diameter = float(np.clip(1.2 * np.sqrt(0.5 * footprint_px / max(len(points), 1)), 1.5, 6.0))
        canvas.paint(points[order, 0], points[order, 1], np.tile(item.color, (len(points), 1)), diameter,
                     0.45 if item.kind == MISS else 0.9)
    canvas.show()
    return _png(figure)


def _edge(item: Marked) -> tuple:
    """Label box edge: red for what is wrong (false positive, miss), else the instance colour."""
    return ERROR_COLOR if item.ring else item.color


def _axis_label(axis: str, origin: float) -> str:
    return f"{axis} (m)" if origin == 0 else f"{axis} \N{MINUS SIGN} {origin:.3f} (m)"


def look_at(center: np.ndarray, extent: float, azimuth_deg: float, elevation_deg: float) -> tuple:
    """Camera (eye (3,), right (3,), up (3,), forward (3,)) looking at ``center`` from
    ``1.2 extent`` away, azimuth measured from +x towards +y, elevation above the xy plane."""
    azimuth, elevation = np.radians(azimuth_deg), np.radians(elevation_deg)
    back = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    eye = center + 1.2 * extent * back
    forward = -back
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return eye, right, np.cross(right, forward), forward


def perspective_png(drawing: Drawing, dpi: int = 120, azimuth_deg: float = -60.0,
                    elevation_deg: float = 35.0) -> bytes:
    """Perspective view from above one corner of the scene (painter's algorithm, module docstring)."""
    marked = drawing.instances + drawing.misses
    low, high = (corner - drawing.origin for corner in view_box(drawing))
    center, extent = 0.5 * (low + high), max(float(np.linalg.norm(high - low)), 1.0)
    scan = drawing.scan - drawing.origin
    scan = scan[_inside(scan, low, high, 0.02 * extent)]  # stray far points would shrink the view
    pieces = [scan, *(m.points - drawing.origin for m in marked)]
    every = np.concatenate(pieces).reshape(-1, 3)
    eye, right, up, forward = look_at(center, extent, azimuth_deg, elevation_deg)

    z_low, z_high = _height_range(drawing)
    colors = [_grey(scan[:, 2] + drawing.origin[2], z_low, z_high)]
    alphas = [np.ones(len(scan))]
    # The scan covers about half of the 11 x 8 in picture.
    diameters = [np.full(len(scan), marker_diameter(len(scan), 0.5 * 88.0 * dpi * dpi))]
    for item in marked:
        colors.append(np.tile(item.color, (len(item.points), 1)))
        alphas.append(np.full(len(item.points), 0.55 if item.kind == MISS else 1.0))
        diameters.append(np.full(len(item.points), 2.4))
    colors, alphas, diameters = np.concatenate(colors), np.concatenate(alphas), np.concatenate(diameters)
    relative = every - eye
    depth = relative @ forward
    visible = depth > 1e-3 * extent
    screen = np.stack([relative @ right, relative @ up], axis=1) / np.maximum(depth, 1e-9)[:, None]
    # Near points larger: the area falls with the square of depth relative to the centre.
    diameters = diameters * np.sqrt(np.clip((1.2 * extent / np.maximum(depth, 1e-9)) ** 2, 0.3, 4.0))
    order = np.flatnonzero(visible)[np.argsort(-depth[visible], kind="stable")]  # far to near
    figure, axes = _figure(11.0, 8.0, dpi)
    tops = np.array([[*(0.5 * (m.points[:, :2].min(axis=0) + m.points[:, :2].max(axis=0))), m.points[:, 2].max()]
                     for m in marked]).reshape(-1, 3) - drawing.origin - eye
    ahead = tops @ forward > 0  # a label behind the camera is not drawn
    at = np.stack([tops @ right, tops @ up], axis=1) / np.where(ahead, tops @ forward, 1.0)[:, None]
    span = np.ptp(screen[visible], axis=0) if visible.any() else np.ones(2)
    lift = _stagger(at, np.array([0.12, 0.04]) * span, step=20.0)
    for item, position, extra, shown in zip(marked, at, lift, ahead):
        if not shown:
            continue
        text_color = ERROR_COLOR if item.ring else "black"
        axes.annotate(item.label, xy=position, xytext=(0, 14 + extra), textcoords="offset points", ha="center",
                      fontsize=9,
                      color=text_color, fontweight="bold",
                      arrowprops={"arrowstyle": "-", "color": item.color, "lw": 1.0},
                      bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": _edge(item),
                            "lw": 1.6 if item.ring else 1.2, "ls": "--" if item.kind == MISS else "-",
                            "alpha": 0.9})
    if len(every) == 0:
        axes.text(0.5, 0.5, "empty scan, no instance", ha="center", va="center", transform=axes.transAxes)
    if visible.any():  # the frame a scatter of these points would autoscale to (5 % margins)
        screen_low, screen_high = screen[visible].min(axis=0), screen[visible].max(axis=0)
        margin = 0.05 * np.maximum(screen_high - screen_low, 1e-9)
        axes.set_xlim(screen_low[0] - margin[0], screen_high[0] + margin[0])
        axes.set_ylim(screen_low[1] - margin[1], screen_high[1] + margin[1])
    axes.set_aspect("equal")
    axes.set_axis_off()
    axes.set_title(drawing.title, fontsize=11)
    axes.legend(handles=_legend_handles(drawing), loc="lower left", fontsize=8, framealpha=0.85)

    canvas = _Canvas(figure, axes)
    # Translucent dots (misses) blend over what the opaque ones alone leave at that pixel.
    opaque = order[alphas[order] >= 1.0]
    if len(opaque) < len(order):
        canvas.paint(screen[opaque, 0], screen[opaque, 1], colors[opaque], diameters[opaque])
        under = canvas.image.copy()
        canvas.image[:] = 1.0
        canvas.paint(screen[order, 0], screen[order, 1], colors[order], diameters[order], alphas[order], under)
    else:
        canvas.paint(screen[order, 0], screen[order, 1], colors[order], diameters[order])
    canvas.show()
    return _png(figure)
