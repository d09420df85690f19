"""Static SVG charts for the session report document (`report_document`): scatter/line, bar and heat-map
charts drawn from the stored numbers, with titled axes that carry their units.

The output is a pure function of the arguments (fixed decimals, no ids, no random salts), so the same
data always gives the same bytes. Coordinates inside an SVG are in its own user units (the viewBox);
data values are in whatever unit the axis title states (the caller says it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from html import escape

WIDTH, HEIGHT = 720, 360
MARGIN_L, MARGIN_R, MARGIN_T, MARGIN_B = 78, 20, 44, 84
PALETTE = ("#1f6feb", "#d9480f", "#2e7d32", "#6f42c1", "#555555", "#b8860b", "#c62828", "#0b7285")


@dataclass(frozen=True)
class Series:
    """One trace of an x–y chart. `kind`: markers | line | lines+markers. `xerr` are (low, high) absolute
    x-limits of an error bar per point (None for none); `labels` are drawn beside the markers."""

    name: str
    xs: Sequence[float]
    ys: Sequence[float]
    kind: str = "markers"
    color: str = PALETTE[0]
    labels: Sequence[str] = ()
    xerr: Sequence[tuple[float, float] | None] = ()
    dash: bool = False
    marker: str = "circle"  # circle | star | diamond


@dataclass(frozen=True)
class Bars:
    """One bar series of a bar chart: a value per category (None: no bar), `err` a ± half-width per bar."""

    name: str
    values: Sequence[float | None]
    color: str = PALETTE[0]
    err: Sequence[float | None] = field(default_factory=tuple)


def _f(v: float) -> str:
    """A coordinate with two decimals (and never '-0.00')."""
    text = f"{v:.2f}"
    return "0.00" if text == "-0.00" else text


def nice_ticks(lo: float, hi: float, n: int = 6) -> list[float]:
    """About `n` round tick values from the last one at or below `lo` up to `hi` (the unit of lo and hi)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return [0.0]
    if hi <= lo:
        lo, hi = lo - 1.0, hi + 1.0
    raw = (hi - lo) / max(1, n - 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    first = math.floor(lo / step) * step
    ticks = []
    k = 0
    while first + k * step <= hi + step * 1e-9:
        ticks.append(round(first + k * step, 10))
        k += 1
    return ticks


def _tick_text(v: float, step: float) -> str:
    digits = max(0, -math.floor(math.log10(step)) + (1 if step / 10 ** math.floor(math.log10(step)) == 2.5 else 0))
    text = f"{v:.{digits}f}"
    return "0" if float(text) == 0 else text


class _Frame:
    """The plot area of one chart: data → SVG coordinates, axes, grid and titles."""

    def __init__(self, x_range: tuple[float, float], y_range: tuple[float, float], x_log: bool = False,
                 width: int = WIDTH, height: int = HEIGHT) -> None:
        self.x_log = x_log
        self.x0, self.x1 = x_range
        self.y0, self.y1 = y_range
        self.w, self.h = width, height
        self.left, self.right = MARGIN_L, width - MARGIN_R
        self.top, self.bottom = MARGIN_T, height - MARGIN_B

    def _xv(self, x: float) -> float:
        return math.log10(x) if self.x_log else x

    def px(self, x: float) -> float:
        a, b = self._xv(self.x0), self._xv(self.x1)
        return self.left + (self._xv(x) - a) / ((b - a) or 1.0) * (self.right - self.left)

    def py(self, y: float) -> float:
        return self.bottom - (y - self.y0) / ((self.y1 - self.y0) or 1.0) * (self.bottom - self.top)

    def axes(self, x_title: str, y_title: str, x_ticks: list[tuple[float, str]],
             y_ticks: list[tuple[float, str]]) -> list[str]:
        out = [f'<rect x="{self.left}" y="{self.top}" width="{self.right - self.left}" '
               f'height="{self.bottom - self.top}" fill="none" stroke="#999"/>']
        for v, text in y_ticks:
            y = _f(self.py(v))
            out.append(f'<line x1="{self.left}" x2="{self.right}" y1="{y}" y2="{y}" stroke="#e5e8ec"/>')
            out.append(f'<text x="{self.left - 6}" y="{y}" text-anchor="end" dominant-baseline="middle">'
                       f'{escape(text)}</text>')
        for v, text in x_ticks:
            x = _f(self.px(v))
            out.append(f'<line x1="{x}" x2="{x}" y1="{self.bottom}" y2="{self.bottom + 5}" stroke="#999"/>')
            out.append(f'<text x="{x}" y="{self.bottom + 18}" text-anchor="middle">{escape(text)}</text>')
        mid_x, mid_y = (self.left + self.right) / 2, (self.top + self.bottom) / 2
        out.append(f'<text x="{_f(mid_x)}" y="{self.bottom + 40}" text-anchor="middle" class="axis-title">'
                   f'{escape(x_title)}</text>')
        out.append(f'<text transform="translate(18 {_f(mid_y)}) rotate(-90)" text-anchor="middle" '
                   f'class="axis-title">{escape(y_title)}</text>')
        return out


def _svg(title: str, body: list[str], legend: list[tuple[str, str, str]], width: int = WIDTH,
         height: int = HEIGHT) -> str:
    """The whole <svg>: its accessible title, the chart title, the body and a legend (name, colour, shape)."""
    rows = []
    x, y = MARGIN_L, height - 22
    for name, color, shape in legend:
        sym = (f'<line x1="{x}" x2="{x + 18}" y1="{y - 4}" y2="{y - 4}" stroke="{color}" stroke-width="2"/>'
               if shape == "line" else f'<rect x="{x + 4}" y="{y - 9}" width="10" height="10" fill="{color}"/>')
        rows.append(f'{sym}<text x="{x + 24}" y="{y}">{escape(name)}</text>')
        x += 30 + int(6.2 * len(name))
        if x > width - 160:
            x, y = MARGIN_L, y + 14
    return (f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height + max(0, y - (height - 22))}" '
            f'role="img" class="chart" font-family="sans-serif" font-size="11">'
            f'<title>{escape(title)}</title>'
            + _title_lines(title)
            + "".join(body) + "".join(rows) + "</svg>")


def _title_lines(title: str, width_chars: int = 92) -> str:
    """The chart's title in bold, broken at spaces into lines of at most `width_chars` (two at most fit)."""
    lines, line = [], ""
    for word in title.split(" "):
        if line and len(line) + 1 + len(word) > width_chars:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}" if line else word
    lines.append(line)
    size = 13 if len(lines) == 1 else 11.5
    return "".join(f'<text x="{MARGIN_L}" y="{16 + 14 * i if len(lines) > 1 else 22}" font-size="{size}" '
                   f'font-weight="bold">{escape(text)}</text>' for i, text in enumerate(lines[:2]))


def _extent(values: list[float], pad: float = 0.08, include_zero: bool = False) -> tuple[float, float]:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if include_zero:
        vals.append(0.0)
    if not vals:
        return 0.0, 1.0
    lo, hi = min(vals), max(vals)
    span = (hi - lo) or (abs(hi) or 1.0)
    return lo - pad * span, hi + pad * span


def _marker(shape: str, x: float, y: float, color: str) -> str:
    if shape == "star":
        pts = []
        for k in range(10):
            r = 8 if k % 2 == 0 else 3.5
            a = math.pi / 2 + k * math.pi / 5
            pts.append(f"{_f(x + r * math.cos(a))},{_f(y - r * math.sin(a))}")
        return f'<polygon points="{" ".join(pts)}" fill="{color}"/>'
    if shape == "diamond":
        return (f'<polygon points="{_f(x)},{_f(y - 6)} {_f(x + 6)},{_f(y)} {_f(x)},{_f(y + 6)} '
                f'{_f(x - 6)},{_f(y)}" fill="{color}"/>')
    return f'<circle cx="{_f(x)}" cy="{_f(y)}" r="4.5" fill="{color}"/>'


def xy_chart(title: str, x_title: str, y_title: str, series: Sequence[Series], zero_line: bool = False,
             x_log: bool = False, x_tick_values: Sequence[float] | None = None) -> str:
    """A scatter/line chart of `series` (x and y in the units the titles state)."""
    xs = [x for s in series for x in s.xs] + [v for s in series for e in s.xerr if e for v in e]
    ys = [y for s in series for y in s.ys]
    if x_log:
        pos = [x for x in xs if x > 0] or [1.0]
        x_range = (min(pos) / 1.3, max(pos) * 1.3)
    else:
        x_range = _extent(xs)
    y_range = _extent(ys, include_zero=zero_line)
    frame = _Frame(x_range, y_range, x_log=x_log)
    yt = nice_ticks(*y_range)
    y_step = yt[1] - yt[0] if len(yt) > 1 else 1.0
    y_ticks = [(v, _tick_text(v, y_step)) for v in yt if y_range[0] <= v <= y_range[1]]
    if x_log:
        x_ticks = [(v, f"{v:g}") for v in (x_tick_values or sorted(set(xs))) if v > 0]
    else:
        xt = nice_ticks(*x_range)
        x_step = xt[1] - xt[0] if len(xt) > 1 else 1.0
        x_ticks = [(v, _tick_text(v, x_step)) for v in xt if x_range[0] <= v <= x_range[1]]
    body = frame.axes(x_title, y_title, x_ticks, y_ticks)
    if zero_line and y_range[0] < 0 < y_range[1]:
        y = _f(frame.py(0.0))
        body.append(f'<line x1="{frame.left}" x2="{frame.right}" y1="{y}" y2="{y}" stroke="#777" '
                    f'stroke-dasharray="2 3"/>')
    legend = []
    for s in series:
        pts = [(frame.px(x), frame.py(y)) for x, y in zip(s.xs, s.ys, strict=True)
               if math.isfinite(x) and math.isfinite(y) and (x > 0 or not x_log)]
        if "line" in s.kind and len(pts) > 1:
            dash = ' stroke-dasharray="6 4"' if s.dash else ""
            body.append(f'<polyline fill="none" stroke="{s.color}" stroke-width="2"{dash} points="'
                        + " ".join(f"{_f(x)},{_f(y)}" for x, y in pts) + '"/>')
        for i, e in enumerate(s.xerr):
            if e is not None and i < len(s.ys):
                ey = frame.py(s.ys[i])
                a, b = _f(frame.px(e[0])), _f(frame.px(e[1]))
                body.append(f'<path d="M{a} {_f(ey)}H{b}M{a} {_f(ey - 5)}v10M{b} {_f(ey - 5)}v10" '
                            f'stroke="{s.color}" stroke-width="1.5" fill="none"/>')
        if "markers" in s.kind:
            body.extend(_marker(s.marker, x, y, s.color) for x, y in pts)
        for (lx, ly), label in zip(pts, s.labels, strict=False):
            body.append(f'<text x="{_f(lx)}" y="{_f(ly - 9)}" text-anchor="middle">{escape(label)}</text>')
        legend.append((s.name, s.color, "line" if s.kind == "line" else "box"))
    return _svg(title, body, legend)


def bar_chart(title: str, x_title: str, y_title: str, categories: Sequence[str], bars: Sequence[Bars],
              limit: tuple[float, str] | None = None) -> str:
    """Bars per category (values in the unit `y_title` states); `limit` (value, name) a dotted red line."""
    values = [v for b in bars for v in b.values if v is not None]
    values += [v + e for b in bars for v, e in zip(b.values, b.err, strict=False) if v is not None and e]
    if limit is not None:
        values.append(limit[0])
    y_range = (0.0, 1.1 * max(values) if values and max(values) > 0 else 1.0)
    frame = _Frame((0.0, float(max(1, len(categories)))), y_range)
    yt = nice_ticks(*y_range)
    y_step = yt[1] - yt[0] if len(yt) > 1 else 1.0
    y_ticks = [(v, _tick_text(v, y_step)) for v in yt if v <= y_range[1]]
    body = frame.axes(x_title, y_title, [], y_ticks)
    slot = (frame.right - frame.left) / max(1, len(categories))
    width = 0.8 * slot / max(1, len(bars))
    for i, name in enumerate(categories):
        cx = frame.left + (i + 0.5) * slot
        body.append(f'<text transform="translate({_f(cx)} {frame.bottom + 8}) rotate(45)" font-size="10">'
                    f'{escape(name)}</text>' if len(categories) > 12 else
                    f'<text x="{_f(cx)}" y="{frame.bottom + 16}" text-anchor="middle">{escape(name)}</text>')
    for j, b in enumerate(bars):
        for i, v in enumerate(b.values):
            if v is None or not math.isfinite(v):
                continue
            x = frame.left + i * slot + 0.1 * slot + j * width
            y = frame.py(v)
            body.append(f'<rect x="{_f(x)}" y="{_f(y)}" width="{_f(width)}" height="{_f(frame.bottom - y)}" '
                        f'fill="{b.color}"/>')
            e = b.err[i] if i < len(b.err) else None
            if e:
                body.append(f'<path d="M{_f(x + width / 2)} {_f(frame.py(v - e))}V{_f(frame.py(v + e))}" stroke="#222" '
                            f'stroke-width="1.2"/>')
    legend = [(b.name, b.color, "box") for b in bars]
    if limit is not None:
        ly = _f(frame.py(limit[0]))
        body.append(f'<line x1="{frame.left}" x2="{frame.right}" y1="{ly}" y2="{ly}" stroke="#c62828" '
                    f'stroke-dasharray="3 3" stroke-width="1.5"/>')
        legend.append((limit[1], "#c62828", "line"))
    return _svg(title, body, legend)


def heatmap(title: str, x_title: str, y_title: str, counts: Sequence[Sequence[float]], width_px: float,
            height_px: float) -> str:
    """Cell counts over an image of `width_px` × `height_px` pixels (row 0 at the top, as in the image)."""
    rows, cols = len(counts), len(counts[0]) if counts else 0
    frame = _Frame((0.0, width_px), (height_px, 0.0), height=HEIGHT)
    top = max((v for row in counts for v in row), default=0) or 1
    body = []
    cw, ch = width_px / max(1, cols), height_px / max(1, rows)
    for j, row in enumerate(counts):
        for i, v in enumerate(row):
            shade = 1 - v / top
            g = int(48 + 207 * shade)
            color = f"rgb({int(8 + 247 * shade)},{g},{int(107 + 148 * shade)})"
            x0, x1 = frame.px(i * cw), frame.px((i + 1) * cw)
            y0, y1 = frame.py(j * ch), frame.py((j + 1) * ch)
            body.append(f'<rect x="{_f(x0)}" y="{_f(min(y0, y1))}" width="{_f(x1 - x0)}" '
                        f'height="{_f(abs(y1 - y0))}" fill="{color}"><title>{int(v)} corners</title></rect>')
    xt = nice_ticks(0, width_px)
    yt = nice_ticks(0, height_px)
    body += frame.axes(x_title, y_title, [(v, f"{v:g}") for v in xt if v <= width_px],
                       [(v, f"{v:g}") for v in yt if v <= height_px])
    return _svg(title, body, [(f"darkest = {int(top)} corners per cell, white = none", "#08306b", "box")])
