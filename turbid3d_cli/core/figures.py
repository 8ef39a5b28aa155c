"""Figures drawn with OpenCV primitives (matplotlib is not a dependency).

Every function returns a BGR uint8 image; writing is the caller's (io) business.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .crosscheck import TRUST_COLOURS, TRUST_NAMES

FONT = cv2.FONT_HERSHEY_SIMPLEX
WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
GREY = (200, 200, 200)
#: BGR line colours for plotted series
PALETTE = [(0, 150, 0), (200, 80, 30), (30, 30, 200), (150, 0, 150), (0, 150, 200),
           (90, 90, 90)]


def _bgr(rgb):
    return tuple(int(c) for c in rgb[::-1])


def _scale_for(shape, target=480):
    return max(1, int(round(target / max(shape[0], 1))))


def class_map_image(*trust_maps, titles=("camera 1", "camera 2")):
    """Side-by-side class maps in the paper's Fig. 11 colours, with a legend."""
    tiles = []
    for i, t in enumerate(trust_maps):
        rgb = TRUST_COLOURS[np.asarray(t)]
        s = _scale_for(t.shape)
        img = cv2.resize(np.ascontiguousarray(rgb[..., ::-1]), None, fx=s, fy=s,
                         interpolation=cv2.INTER_NEAREST)
        img = cv2.copyMakeBorder(img, 28, 4, 4, 4, cv2.BORDER_CONSTANT, value=WHITE)
        cv2.putText(img, titles[i] if i < len(titles) else f"camera {i + 1}", (6, 20), FONT,
                    0.6, BLACK, 1, cv2.LINE_AA)
        tiles.append(img)
    h = max(t.shape[0] for t in tiles)
    tiles = [cv2.copyMakeBorder(t, 0, h - t.shape[0], 0, 0, cv2.BORDER_CONSTANT, value=WHITE)
             for t in tiles]
    body = np.hstack(tiles)
    legend = np.full((30, body.shape[1], 3), 255, np.uint8)
    x = 6
    for name, col in zip(TRUST_NAMES, TRUST_COLOURS):
        cv2.rectangle(legend, (x, 8), (x + 16, 24), _bgr(col), -1)
        cv2.putText(legend, name, (x + 20, 22), FONT, 0.45, BLACK, 1, cv2.LINE_AA)
        x += 30 + 9 * len(name)
    return np.vstack([body, legend])


def depth_image(depth, *, lo=None, hi=None, title=""):
    """A depth map (H, W) in mm as a colour image (NaN: black), with its range printed."""
    d = np.asarray(depth, np.float64)
    fin = np.isfinite(d)
    if lo is None:
        lo = float(np.nanpercentile(d, 1)) if fin.any() else 0.0
    if hi is None:
        hi = float(np.nanpercentile(d, 99)) if fin.any() else 1.0
    hi = max(hi, lo + 1e-6)
    g = np.clip((np.nan_to_num(d, nan=lo) - lo) / (hi - lo), 0, 1)
    img = cv2.applyColorMap((g * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~fin] = 0
    s = _scale_for(d.shape)
    img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST)
    img = cv2.copyMakeBorder(img, 28, 4, 4, 4, cv2.BORDER_CONSTANT, value=WHITE)
    cv2.putText(img, f"{title}  z {lo:.0f}..{hi:.0f} mm", (6, 20), FONT, 0.5, BLACK, 1,
                cv2.LINE_AA)
    return img


def tile(images, cols=2):
    """Arrange images in a grid (padded with white)."""
    if not images:
        return np.full((10, 10, 3), 255, np.uint8)
    h = max(i.shape[0] for i in images)
    w = max(i.shape[1] for i in images)
    padded = [cv2.copyMakeBorder(i, 0, h - i.shape[0], 0, w - i.shape[1], cv2.BORDER_CONSTANT,
                                 value=WHITE) for i in images]
    while len(padded) % cols:
        padded.append(np.full((h, w, 3), 255, np.uint8))
    rows = [np.hstack(padded[r:r + cols]) for r in range(0, len(padded), cols)]
    return np.vstack(rows)


class Axes:
    """A minimal 2-D plot: linear or log axes, lines, markers, legend, labels."""

    def __init__(self, xlim, ylim, *, size=(640, 420), logx=False, logy=False, title="",
                 xlabel="", ylabel="", floor_label=None):
        """`floor_label`: the text of a log axis' lowest tick, where the plotted values are
        clamped (e.g. "<=1e-5", so that a rate of 0 does not read 1e-5)."""
        self.w, self.h = size
        self.floor_label = floor_label
        self.logx, self.logy = logx, logy
        self.x0, self.x1 = self._t(xlim[0], logx), self._t(xlim[1], logx)
        self.y0, self.y1 = self._t(ylim[0], logy), self._t(ylim[1], logy)
        if self.x1 <= self.x0:
            self.x1 = self.x0 + 1
        if self.y1 <= self.y0:
            self.y1 = self.y0 + 1
        self.ml, self.mr, self.mt, self.mb = 70, 20, 36, 50
        self.img = np.full((self.h, self.w, 3), 255, np.uint8)
        self.legend = []
        self._frame(title, xlabel, ylabel)

    @staticmethod
    def _t(v, log):
        return math.log10(max(v, 1e-12)) if log else float(v)

    def px(self, x, y):
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        tx = np.log10(np.maximum(x, 1e-12)) if self.logx else x
        ty = np.log10(np.maximum(y, 1e-12)) if self.logy else y
        u = self.ml + (tx - self.x0) / (self.x1 - self.x0) * (self.w - self.ml - self.mr)
        v = self.h - self.mb - (ty - self.y0) / (self.y1 - self.y0) * (self.h - self.mt - self.mb)
        return u, v

    def _ticks(self, a, b, log):
        if log:
            return [10.0 ** e for e in range(int(math.floor(a)), int(math.ceil(b)) + 1)]
        span = b - a
        step = 10 ** math.floor(math.log10(span / 5)) if span > 0 else 1
        for m in (1, 2, 5, 10):
            if span / (step * m) <= 6:
                step *= m
                break
        first = math.ceil(a / step) * step
        return list(np.arange(first, b + step * 1e-6, step))

    def _tick_text(self, value, low, log):
        if self.floor_label and log and abs(math.log10(value) - low) < 1e-9:
            return self.floor_label
        return _fmt(value)

    def _frame(self, title, xlabel, ylabel):
        im = self.img
        l, t, r, b = self.ml, self.mt, self.w - self.mr, self.h - self.mb
        for xt in self._ticks(self.x0, self.x1, self.logx):
            u, _ = self.px(xt, 10 ** self.y0 if self.logy else self.y0)
            if l - 1 <= u <= r + 1:
                cv2.line(im, (int(u), t), (int(u), b), (235, 235, 235), 1)
                text = self._tick_text(xt, self.x0, self.logx)
                (tw, _), _ = cv2.getTextSize(text, FONT, 0.4, 1)
                cv2.putText(im, text, (int(u) - tw // 2, b + 18), FONT, 0.4, BLACK, 1,
                            cv2.LINE_AA)  # centred under its grid line
        for yt in self._ticks(self.y0, self.y1, self.logy):
            _, v = self.px(10 ** self.x0 if self.logx else self.x0, yt)
            if t - 1 <= v <= b + 1:
                cv2.line(im, (l, int(v)), (r, int(v)), (235, 235, 235), 1)
                cv2.putText(im, self._tick_text(yt, self.y0, self.logy), (4, int(v) + 4),
                            FONT, 0.4, BLACK, 1, cv2.LINE_AA)
        cv2.rectangle(im, (l, t), (r, b), BLACK, 1)
        cv2.putText(im, title, (l, 22), FONT, 0.55, BLACK, 1, cv2.LINE_AA)
        cv2.putText(im, xlabel, ((l + r) // 2 - 4 * len(xlabel), self.h - 12), FONT, 0.45,
                    BLACK, 1, cv2.LINE_AA)
        cv2.putText(im, ylabel, (4, t - 8), FONT, 0.45, BLACK, 1, cv2.LINE_AA)

    def _clip(self):
        return (self.ml, self.mt, self.w - self.mr, self.h - self.mb)

    def line(self, x, y, *, colour, label=None, thickness=2, marker=True, radius=4):
        u, v = self.px(x, y)
        ok = np.isfinite(u) & np.isfinite(v)
        pts = np.stack([u[ok], v[ok]], axis=1).astype(np.int32)
        sub = self._canvas()
        if len(pts) > 1:
            cv2.polylines(sub, [pts], False, colour, thickness, cv2.LINE_AA)
        if marker:
            for p in pts:
                cv2.circle(sub, (int(p[0]), int(p[1])), radius, colour, -1, cv2.LINE_AA)
        self._paste(sub)
        if label:
            self.legend.append((label, colour))

    def points(self, x, y, *, colour, label=None, radius=1):
        u, v = self.px(x, y)
        ok = np.isfinite(u) & np.isfinite(v)
        sub = self._canvas()
        for a, b in zip(u[ok].astype(int), v[ok].astype(int)):
            cv2.circle(sub, (int(a), int(b)), radius, colour, -1)
        self._paste(sub)
        if label:
            self.legend.append((label, colour))

    def marker(self, x, y, *, colour, label=None, size=8):
        u, v = self.px([x], [y])
        if np.isfinite(u[0]) and np.isfinite(v[0]):
            sub = self._canvas()
            cv2.drawMarker(sub, (int(u[0]), int(v[0])), colour, cv2.MARKER_STAR, 2 * size, 2,
                           cv2.LINE_AA)
            self._paste(sub)
        if label:
            self.legend.append((label, colour))

    def _canvas(self):
        return self.img.copy()

    def _paste(self, sub):
        l, t, r, b = self._clip()
        self.img[t:b + 1, l:r + 1] = sub[t:b + 1, l:r + 1]

    def render(self):
        im = self.img.copy()
        y = self.mt + 16
        for label, colour in self.legend:
            x = self.w - self.mr - 12 - 8 * len(label) - 24
            cv2.rectangle(im, (x - 4, y - 12), (self.w - self.mr - 4, y + 5), WHITE, -1)
            cv2.line(im, (x, y - 4), (x + 18, y - 4), colour, 3)
            cv2.putText(im, label, (x + 24, y), FONT, 0.42, BLACK, 1, cv2.LINE_AA)
            y += 18
        return im


def _fmt(v):
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1000 or a < 0.01:
        return f"{v:.0e}".replace("e+0", "e").replace("e-0", "e-")
    if float(v).is_integer():
        return f"{int(v)}"
    return f"{v:.2g}" if a < 1 else f"{v:.3g}"
