"""A tiny PNG plot renderer in numpy, for Blender (which ships no matplotlib).

It draws what :func:`opd_core.report.plot.write_plot` draws with matplotlib, on a log-log grid:
the grid's runs as grey dots, the extension's as blue squares, the Pareto front as a red polyline
with labels, the recommendation as a large green dot, the tolerance as a green line and the cost
cap as an orange one. Text uses a 3×5 bitmap font of the characters the labels need.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

# 3×5 glyphs, rows top to bottom, 3 bits per row (MSB = left column).
_FONT = {
    "0": (7, 5, 5, 5, 7), "1": (2, 6, 2, 2, 7), "2": (7, 1, 7, 4, 7), "3": (7, 1, 7, 1, 7),
    "4": (5, 5, 7, 1, 1), "5": (7, 4, 7, 1, 7), "6": (7, 4, 7, 5, 7), "7": (7, 1, 1, 1, 1),
    "8": (7, 5, 7, 5, 7), "9": (7, 5, 7, 1, 7), ".": (0, 0, 0, 0, 2), "%": (5, 1, 2, 4, 5),
    "s": (0, 3, 6, 3, 6), "i": (2, 0, 2, 2, 2), "x": (0, 5, 2, 5, 0), "×": (0, 5, 2, 5, 0),
    "e": (0, 7, 7, 4, 7), "-": (0, 0, 7, 0, 0), "+": (0, 2, 7, 2, 0), " ": (0, 0, 0, 0, 0),
    "t": (2, 7, 2, 2, 3), "o": (0, 7, 5, 5, 7), "l": (2, 2, 2, 2, 2), "r": (0, 7, 4, 4, 4),
    "m": (0, 7, 7, 5, 5), "a": (0, 7, 1, 7, 7), "n": (0, 7, 5, 5, 5), "c": (0, 7, 4, 4, 7),
    "f": (3, 2, 7, 2, 2), "p": (0, 7, 5, 7, 4), "u": (0, 5, 5, 5, 7), "d": (1, 7, 5, 5, 7),
    "(": (1, 2, 2, 2, 1), ")": (4, 2, 2, 2, 4), "/": (1, 1, 2, 4, 4), ":": (0, 2, 0, 2, 0),
}

_GREY = np.array([150, 150, 150], np.uint8)
_RED = np.array([214, 39, 40], np.uint8)
_GREEN = np.array([44, 160, 44], np.uint8)
_BLACK = np.array([30, 30, 30], np.uint8)
_BLUE = np.array([31, 119, 180], np.uint8)
_ORANGE = np.array([255, 127, 14], np.uint8)


def _text(img: np.ndarray, x: int, y: int, s: str, color: np.ndarray, scale: int = 2) -> None:
    h, w = img.shape[:2]
    for ch in s:
        glyph = _FONT.get(ch, _FONT[" "])
        for r, bits in enumerate(glyph):
            for c in range(3):
                if bits & (4 >> c):
                    y0, x0 = y + r * scale, x + c * scale
                    if 0 <= y0 < h - scale and 0 <= x0 < w - scale:
                        img[y0 : y0 + scale, x0 : x0 + scale] = color
        x += 4 * scale


def _line(img: np.ndarray, p0: tuple[float, float], p1: tuple[float, float], color: np.ndarray) -> None:
    n = int(max(abs(p1[0] - p0[0]), abs(p1[1] - p0[1]))) + 1
    xs = np.linspace(p0[0], p1[0], n).round().astype(int)
    ys = np.linspace(p0[1], p1[1], n).round().astype(int)
    keep = (xs >= 0) & (xs < img.shape[1]) & (ys >= 0) & (ys < img.shape[0])
    img[ys[keep], xs[keep]] = color


def _dot(img: np.ndarray, x: float, y: float, color: np.ndarray, r: int = 3) -> None:
    xi, yi = int(round(x)), int(round(y))
    y0, y1 = max(yi - r, 0), min(yi + r + 1, img.shape[0])
    x0, x1 = max(xi - r, 0), min(xi + r + 1, img.shape[1])
    img[y0:y1, x0:x1] = color


def encode_png(rgb: np.ndarray) -> bytes:
    """(H, W, 3) uint8 → PNG bytes (8-bit RGB, no filter)."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[row].tobytes() for row in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )


def write_plot_png(
    path: Path,
    times: np.ndarray,
    errors: np.ndarray,
    labels: list[str],
    front: list[int],
    title: str,
    tolerance_pct: float | None,
    reference_error_pct: float | None,
    size: tuple[int, int] = (720, 520),
    *,
    extension: np.ndarray | None = None,
    recommended: int | None = None,
    max_seconds_per_frame: float | None = None,
) -> Path:
    """Render the report plot without matplotlib and write it to ``path`` (the arguments are
    :func:`opd_core.report.plot.write_plot`'s; ``times`` are seconds per frame)."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 70, w - 20, 40, h - 50
    ok = np.isfinite(errors) & (errors > 0) & np.isfinite(times) & (times > 0)
    ext = np.zeros(times.shape[0], bool) if extension is None else np.asarray(extension, bool)
    lt = np.log10(times[ok]) if ok.any() else np.array([0.0, 1.0])
    le = np.log10(errors[ok]) if ok.any() else np.array([0.0, 1.0])
    extra = [np.log10(tolerance_pct)] if tolerance_pct else []
    if max_seconds_per_frame:
        lt = np.append(lt, np.log10(max_seconds_per_frame))
    tmin, tmax = np.floor(lt.min()), np.ceil(lt.max() + 1e-9)
    emin, emax = np.floor(min([le.min()] + extra)), np.ceil(max([le.max()] + extra) + 1e-9)
    tmax = max(tmax, tmin + 1)
    emax = max(emax, emin + 1)

    def px(lx: float, ly: float) -> tuple[float, float]:
        return (left + (lx - tmin) / (tmax - tmin) * (right - left),
                bottom - (ly - emin) / (emax - emin) * (bottom - top))

    for d in range(int(tmin), int(tmax) + 1):
        x, _ = px(d, emin)
        _line(img, (x, top), (x, bottom), np.array([225, 225, 225], np.uint8))
        _text(img, int(x) - 10, bottom + 8, f"1e{d}", _BLACK)
    for d in range(int(emin), int(emax) + 1):
        _, y = px(tmin, d)
        _line(img, (left, y), (right, y), np.array([225, 225, 225], np.uint8))
        _text(img, 8, int(y) - 5, f"1e{d}", _BLACK)
    _line(img, (left, bottom), (right, bottom), _BLACK)
    _line(img, (left, top), (left, bottom), _BLACK)
    _text(img, left, 12, title.lower(), _BLACK)
    _text(img, right - 200, h - 18, "time s per frame", _BLACK)
    _text(img, 8, 24, "error %", _BLACK)
    if tolerance_pct:
        _, y = px(tmin, np.log10(tolerance_pct))
        _line(img, (left, y), (right, y), _GREEN)
    if max_seconds_per_frame:
        x, _ = px(np.log10(max_seconds_per_frame), emin)
        _line(img, (x, top), (x, bottom), _ORANGE)
    for k in np.flatnonzero(ok):
        p = px(np.log10(times[k]), np.log10(errors[k]))
        if ext[k]:
            _dot(img, *p, _BLUE, r=4)
            _dot(img, *p, np.array([255, 255, 255], np.uint8), r=2)
        else:
            _dot(img, *p, _GREY)
    pts = [px(np.log10(times[k]), np.log10(errors[k])) for k in front if ok[k]]
    for a, b in zip(pts[:-1], pts[1:]):
        _line(img, a, b, _RED)
    for k, p in zip([k for k in front if ok[k]], pts):
        _dot(img, *p, _RED, r=4)
        _text(img, int(p[0]) + 6, int(p[1]) - 14, labels[k], _RED)
    if recommended is not None and ok[recommended]:
        p = px(np.log10(times[recommended]), np.log10(errors[recommended]))
        _dot(img, *p, _GREEN, r=6)
        _text(img, int(p[0]) + 8, int(p[1]) + 6, labels[recommended], _GREEN)
    path = Path(path)
    path.write_bytes(encode_png(img))
    return path
