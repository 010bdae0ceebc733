"""Headless pictures of a registered scene (matplotlib, Agg): a top view and a perspective view.

Both draw the scan in grey (darker = higher), each instance's model as surface points in
its own colour (``plugins.export.common.instance_colors``) with its name, and, where ground
truth is known, the ground-truth instances nobody found (misses) as red points with a red
dashed ring, and the predictions that match no ground truth (false positives) with a red
ring and a red "FP" label. Coordinates are drawn relative to a display origin (the scan's
origin), so georeferenced scans do not print seven-digit tick labels.

The perspective view is a projection of its own rather than mplot3d: all points are depth
sorted and drawn in one scatter from far to near (painter's algorithm), so near surfaces hide
far ones, which mplot3d does not do across collections.
"""

from __future__ import annotations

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


def marker_area(count: int, area_px: float, dpi: int, fill: float = 0.7) -> float:
    """Scatter marker area (points^2) for ``count`` points spread over ``area_px`` pixels.

    A marker about ``fill`` times the mean spacing between points: a dense scan stays fine
    grained, a sparse one (a coarse test cloud, a thinned scan) does not vanish; 1 to 5 px.
    """
    spacing = np.sqrt(area_px / max(count, 1))
    return _pixels(float(np.clip(fill * spacing, 1.0, 5.0)), dpi)


def _pixels(diameter_px: float, dpi: int) -> float:
    """Scatter area (points^2) of a round marker ``diameter_px`` pixels wide."""
    return (diameter_px * 72.0 / dpi) ** 2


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
    if len(drawing.scan):
        scan = drawing.scan - drawing.origin
        order = np.argsort(scan[:, 2], kind="stable")  # higher points drawn last: what a top view sees
        # Points that fall inside the frame set the density (the frame ignores stray ones).
        inside = int(_inside(scan[:, :2], low, high, 0.0).sum())
        size = marker_area(inside, float(np.prod(figure.get_size_inches())) * dpi * dpi * 0.7, dpi)
        axes.scatter(scan[order, 0], scan[order, 1], s=size, c=_grey(scan[order, 2] + drawing.origin[2],
                     z_low, z_high), marker="o", linewidths=0, rasterized=True)
    centers = np.array([0.5 * (m.points[:, :2].min(axis=0) + m.points[:, :2].max(axis=0)) for m in marked]
                       ).reshape(-1, 2) - drawing.origin[:2]
    lift = _stagger(centers, 0.08 * width)
    for item, extra in zip(marked, lift):
        points = item.points - drawing.origin
        order = np.argsort(points[:, 2], kind="stable")
        alpha = 0.45 if item.kind == MISS else 0.9
        # Markers sized to the model's footprint in pixels so that it reads as one solid shape.
        pixels_per_m = figure.get_size_inches()[0] * dpi / width[0]
        footprint_px = float(np.prod(np.ptp(points[:, :2], axis=0) + 0.01)) * pixels_per_m ** 2
        size = _pixels(float(np.clip(1.2 * np.sqrt(0.5 * footprint_px / max(len(points), 1)), 1.5, 6.0)), dpi)
        axes.scatter(points[order, 0], points[order, 1], s=size, color=item.color, alpha=alpha,
                     marker="o", linewidths=0, rasterized=True)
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
    colors = [np.concatenate([_grey(scan[:, 2] + drawing.origin[2], z_low, z_high), np.ones((len(scan), 1))], 1)]
    # The scan covers about half of the 11 x 8 in picture.
    sizes = [np.full(len(scan), marker_area(len(scan), 0.5 * 88.0 * dpi * dpi, dpi))]
    for item in marked:
        rgba = (*item.color, 0.55 if item.kind == MISS else 1.0)
        colors.append(np.tile(rgba, (len(item.points), 1)))
        sizes.append(np.full(len(item.points), _pixels(2.4, dpi)))
    colors, sizes = np.concatenate(colors), np.concatenate(sizes)
    relative = every - eye
    depth = relative @ forward
    visible = depth > 1e-3 * extent
    screen = np.stack([relative @ right, relative @ up], axis=1) / np.maximum(depth, 1e-9)[:, None]
    # Near points larger: the size falls with the square of depth relative to the centre.
    sizes = sizes * np.clip((1.2 * extent / np.maximum(depth, 1e-9)) ** 2, 0.3, 4.0)
    order = np.argsort(-depth[visible], kind="stable")  # far to near
    figure, axes = _figure(11.0, 8.0, dpi)
    axes.scatter(screen[visible][order, 0], screen[visible][order, 1], s=sizes[visible][order],
                 c=colors[visible][order], marker="o", linewidths=0, rasterized=True)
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
    axes.set_aspect("equal")
    axes.set_axis_off()
    axes.set_title(drawing.title, fontsize=11)
    axes.legend(handles=_legend_handles(drawing), loc="lower left", fontsize=8, framealpha=0.85)
    return _png(figure)
