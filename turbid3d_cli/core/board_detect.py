"""Find the calibration board's inner corners in an image and give each its identity.

The detector is built for the marked checkerboard of core/board.py, whose marker merges
black squares and turns two corners into T-junctions (where OpenCV's detectors often
fail or put the corner pixels off), and for plain checkerboards:

1. saddle points: the Hessian determinant of the smoothed image is strongly negative at
   an X-junction; local maxima of -det are refined with cornerSubPix and kept only if a
   ring around them alternates dark/bright four times (an X, not an edge or a T);
2. grid growing: from a seed with four neighbours, each next corner is predicted by
   linear extrapolation along its row or column (valid under perspective and strong
   lens distortion), and accepted within a fraction of the local spacing;
3. a grid of exactly inner_cols x inner_rows (either way round) is required; missing
   interior corners (the marker's T-junctions) are filled from a local homography and
   flagged;
4. identity: every orientation of the grid that is not a mirror image is scored by how
   well the board's albedo pattern (core.board.albedo, marker included) predicts the
   image. The marker (or, on a plain board with inner_cols + inner_rows odd, the colour
   of the squares) decides. A plain board that is symmetric keeps the orientation
   whose x axis points most nearly right in the image, so that cameras side by side
   agree.

OpenCV's findChessboardCorners / findChessboardCornersSB are tried as a fallback.
All outputs are in pixel-centre coordinates, row-major corner order as
core.board.object_points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..config import BoardConfig
from .board import albedo, object_points


@dataclass
class BoardDetection:
    """corners (N, 2) px in object_points order; `usable` (N,) False where a corner must
    not be used for calibration (a T-junction of the marker, or filled in); `method`,
    `spacing_px` (median corner spacing) and `orientation_margin` (how clearly the
    identity was decided; 0 = by convention only) describe how it was found."""

    corners: np.ndarray
    usable: np.ndarray
    method: str
    spacing_px: float
    orientation_margin: float
    notes: list = field(default_factory=list)


def marker_junctions(board: BoardConfig) -> np.ndarray:
    """(N,) True for corners that the marker turns into T-junctions: the two left corners
    of the marker square (a, b), i.e. inner corners (a - 1, b - 1) and (a - 1, b)."""
    bad = np.zeros(board.inner_rows * board.inner_cols, bool)
    if board.kind != "marked_checkerboard":
        return bad
    a, b = board.marker_square
    for i, j in ((a - 1, b - 1), (a - 1, b)):
        if 0 <= i < board.inner_cols and 0 <= j < board.inner_rows:
            bad[j * board.inner_cols + i] = True
    return bad


def to_uint8(image) -> np.ndarray:
    """A robust 8-bit copy (percentile stretch) of any grey image, for the detectors."""
    img = np.asarray(image, dtype=np.float32)
    lo, hi = np.percentile(img, [1.0, 99.5])
    if hi <= lo:
        hi = lo + 1
    return np.clip((img - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)


def _to_unit_float(image) -> np.ndarray:
    """Full-precision float copy stretched like to_uint8 (sub-pixel work must not see
    8-bit quantisation of a 12-bit image)."""
    img = np.asarray(image, dtype=np.float32)
    lo, hi = np.percentile(img, [1.0, 99.5])
    if hi <= lo:
        hi = lo + 1
    return np.clip((img - lo) / (hi - lo), 0, 1.2).astype(np.float32)


def detect_board(image, board: BoardConfig, *, allow_opencv=True) -> BoardDetection | None:
    """Detect `board` in a grey image (any dtype). None when it is not found."""
    img8 = to_uint8(image)
    imgf = _to_unit_float(image)
    grid = None
    method = "saddle-grid"
    pts = _saddle_points(imgf)
    if len(pts) >= 4:
        grid = _grow_grid(pts, board)
    if grid is None and allow_opencv:
        grid = _opencv_grid(img8, board)
        method = "opencv"
    if grid is None:
        return None
    return _finish(grid, imgf, img8, board, method)


# --------------------------------------------------------------------------- saddles


def _saddle_points(imgf, sigma=1.2, max_points=4000):
    g = cv2.GaussianBlur(imgf, (0, 0), sigma)
    gxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3)
    gyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
    gxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)
    resp = gxy * gxy - gxx * gyy
    resp[:3] = resp[-3:] = 0
    resp[:, :3] = resp[:, -3:] = 0
    peak = resp.max()
    if peak <= 0:
        return np.zeros((0, 2), np.float32)
    local = cv2.dilate(resp, np.ones((5, 5), np.uint8))
    ys, xs = np.nonzero((resp >= local) & (resp > 0.02 * peak))
    order = np.argsort(-resp[ys, xs])[:max_points]
    pts = np.stack([xs[order], ys[order]], axis=1).astype(np.float32)
    if len(pts) == 0:
        return pts
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
    refined = cv2.cornerSubPix(imgf.copy(), pts.reshape(-1, 1, 2).copy(), (2, 2), (-1, -1),
                               crit).reshape(-1, 2)
    moved = np.linalg.norm(refined - pts, axis=1) < 2.0
    pts = refined[moved]
    keep = _ring_alternates(imgf, pts)
    pts = pts[keep]
    # Merge duplicates that converged to the same corner.
    out = []
    for p in pts:
        if all(np.hypot(*(p - q)) > 2.0 for q in out):
            out.append(p)
    return np.array(out, np.float32).reshape(-1, 2)


def _ring_alternates(imgf, pts, radii=(2.5, 3.5)):
    """An X-junction: a ring around it crosses dark/bright exactly four times."""
    h, w = imgf.shape
    ang = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    ok = np.ones(len(pts), bool)
    for r in radii:
        xs = pts[:, 0:1] + r * np.cos(ang)[None]
        ys = pts[:, 1:2] + r * np.sin(ang)[None]
        inside = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
        vals = cv2.remap(imgf, xs.astype(np.float32), ys.astype(np.float32),
                         cv2.INTER_LINEAR)
        lo = vals.min(axis=1, keepdims=True)
        hi = vals.max(axis=1, keepdims=True)
        contrast = (hi - lo)[:, 0]
        b = vals > (lo + hi) / 2
        crossings = (b != np.roll(b, 1, axis=1)).sum(axis=1)
        ok &= inside.all(axis=1) & (crossings == 4) & (contrast > 0.15)
    return ok


# --------------------------------------------------------------------------- grid


def _grow_grid(pts, board: BoardConfig):
    """Grid {(i, j): index into pts} of the expected size, or None."""
    n = len(pts)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    np.fill_diagonal(d, np.inf)
    nn = np.argsort(d, axis=1)[:, :8]
    want = {(board.inner_cols, board.inner_rows), (board.inner_rows, board.inner_cols)}
    tried = 0
    # Seeds: points whose 4 nearest neighbours form two opposite pairs.
    seeds = []
    for k in range(n):
        if n < 5:
            break
        nb = nn[k, :4]
        v = pts[nb] - pts[k]
        dist = np.linalg.norm(v, axis=1)
        if dist.max() > 2.5 * dist.min():
            continue
        score = 0.0
        pairs = []
        for a in range(4):
            for b in range(a + 1, 4):
                s = np.linalg.norm(v[a] + v[b]) / dist.mean()
                pairs.append((s, a, b))
        pairs.sort()
        (s1, a1, b1), = pairs[:1]
        rest = [x for x in range(4) if x not in (a1, b1)]
        s2 = np.linalg.norm(v[rest[0]] + v[rest[1]]) / dist.mean()
        score = s1 + s2
        if score < 0.4:
            seeds.append((score, k, v[a1], v[rest[0]]))
    seeds.sort(key=lambda t: t[0])
    best = None
    for _, k, ax, ay in seeds[:25]:
        tried += 1
        grid = _grow_from(pts, d, k, ax, ay)
        if grid is None:
            continue
        ii = np.array([g[0] for g in grid])
        jj = np.array([g[1] for g in grid])
        dims = (ii.max() - ii.min() + 1, jj.max() - jj.min() + 1)
        if dims in want and len(grid) >= 0.9 * board.inner_cols * board.inner_rows:
            shifted = {(i - ii.min(), j - jj.min()): v for (i, j), v in grid.items()}
            cand = (len(grid), shifted, dims)
            if best is None or cand[0] > best[0]:
                best = cand
            if len(grid) >= board.inner_cols * board.inner_rows - int(
                    marker_junctions(board).sum()):
                break
    if best is None:
        return None
    _, grid, dims = best
    return _grid_array(pts, grid, dims)


def _grow_from(pts, d, seed, ax, ay, tol=0.3):
    grid = {(0, 0): seed}
    used = {seed}
    pos = {(0, 0): pts[seed].astype(np.float64)}
    step = {(0, 0): (np.asarray(ax, np.float64), np.asarray(ay, np.float64))}
    frontier = [(0, 0)]
    while frontier:
        new = []
        for cell in frontier:
            sx, sy = step[cell]
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                t = (cell[0] + di, cell[1] + dj)
                if t in grid:
                    continue
                back = (cell[0] - di, cell[1] - dj)
                if back in pos:
                    pred = 2 * pos[cell] - pos[back]
                else:
                    pred = pos[cell] + di * sx + dj * sy
                spacing = np.linalg.norm(di * sx + dj * sy)
                dist = np.linalg.norm(pts - pred, axis=1)
                k = int(np.argmin(dist))
                if dist[k] > tol * spacing or k in used:
                    continue
                grid[t] = k
                used.add(k)
                pos[t] = pts[k].astype(np.float64)
                nsx, nsy = sx, sy
                if di:
                    nsx = (pos[t] - pos[cell]) * di
                else:
                    nsy = (pos[t] - pos[cell]) * dj
                step[t] = (nsx, nsy)
                new.append(t)
        frontier = new
        if len(grid) > 4000:
            return None
    return grid


def _grid_array(pts, grid, dims):
    """(rows, cols, 2) array with NaN for missing cells; dims = (cols, rows)."""
    cols, rows = dims
    arr = np.full((rows, cols, 2), np.nan)
    for (i, j), k in grid.items():
        arr[j, i] = pts[k]
    return arr


def _opencv_grid(img8, board: BoardConfig):
    size = (board.inner_cols, board.inner_rows)
    attempts = [
        lambda: cv2.findChessboardCornersSB(img8, size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE
                                            | cv2.CALIB_CB_EXHAUSTIVE),
        lambda: cv2.findChessboardCorners(img8, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                          | cv2.CALIB_CB_NORMALIZE_IMAGE),
    ]
    for attempt in attempts:
        ok, c = attempt()
        if ok:
            return c.reshape(board.inner_rows, board.inner_cols, 2).astype(np.float64)
    return None


# --------------------------------------------------------------------------- identity


def _finish(grid, imgf, img8, board: BoardConfig, method):
    rows, cols = grid.shape[:2]
    spacing = _median_spacing(grid)
    cands = []
    for g in _orientations(grid, board):
        if _mirrored(g):
            continue
        cands.append(g)
    if not cands:
        return None
    obj = object_points(board)[:, :2]
    scored = []
    for g in cands:
        flat = g.reshape(-1, 2)
        ok = np.all(np.isfinite(flat), axis=1)
        H, _ = cv2.findHomography(obj[ok], flat[ok], 0)
        if H is None:
            continue
        err, sign = _pattern_fit(imgf, H, board)
        scored.append((err, g, H, sign))
    notes = []
    # A board printed with the other colour parity fits with a negative albedo gain;
    # only if no orientation fits the right way round are those accepted.
    right = [t for t in scored if t[3] > 0 and np.isfinite(t[0])]
    if not right:
        right = [t for t in scored if np.isfinite(t[0])]
        if right:
            notes.append("board colours are inverted relative to turbid3d's convention "
                         "(corner square white)")
    scored = right
    if not scored:
        return None
    scored.sort(key=lambda t: t[0])
    best_err, g, H, _ = scored[0]
    margin = (scored[1][0] - best_err) / max(scored[1][0], 1e-12) if len(scored) > 1 else 1.0
    symmetric = len(scored) > 1 and margin < 0.02
    if symmetric:
        # Indistinguishable: keep the orientation whose x axis points most to the right.
        g = max((s[1] for s in scored if s[0] - best_err < 0.02 * max(s[0], 1e-9)),
                key=lambda gg: _x_axis_rightness(gg))
        margin = 0.0
        notes.append("board orientation is ambiguous (symmetric board): chose x to the right")
    flat = g.reshape(-1, 2).copy()
    missing = ~np.all(np.isfinite(flat), axis=1)
    ok = ~missing
    H, _ = cv2.findHomography(obj[ok], flat[ok], 0)
    if np.any(missing):
        # Fill from a local homography of the nearest detected corners.
        for k in np.nonzero(missing)[0]:
            dd = np.linalg.norm(obj[ok] - obj[k], axis=1)
            near = np.argsort(dd)[:8]
            Hl, _ = cv2.findHomography(obj[ok][near], flat[ok][near], 0)
            Hl = H if Hl is None else Hl
            flat[k] = cv2.perspectiveTransform(obj[k][None, None].astype(np.float64),
                                               Hl)[0, 0]
        notes.append(f"{int(missing.sum())} corner(s) not seen, filled in and not used")
    # Sub-pixel refinement with a window that stays inside the squares, of the corners
    # whose window lies inside the image (a corner filled in beyond the edge of a board
    # seen in part: OpenCV refuses the whole call for one outside)
    win = int(np.clip(round(0.3 * spacing), 2, 6))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.001)
    h, w = imgf.shape

    def inside(p):
        return ((p[:, 0] >= win) & (p[:, 0] <= w - 1 - win)
                & (p[:, 1] >= win) & (p[:, 1] <= h - 1 - win))

    refined = flat.copy()
    fits = inside(flat)
    if fits.any():
        refined[fits] = cv2.cornerSubPix(
            imgf.copy(), flat[fits].astype(np.float32).reshape(-1, 1, 2), (win, win),
            (-1, -1), crit).reshape(-1, 2).astype(np.float64)
    jump = np.linalg.norm(refined - flat, axis=1)
    t_junction = marker_junctions(board)
    usable = ~missing & ~t_junction & fits & (jump < 0.25 * spacing)
    corners = np.where(usable[:, None], refined, flat)
    usable &= inside(corners)
    return BoardDetection(corners=corners, usable=usable, method=method,
                          spacing_px=float(spacing), orientation_margin=float(margin),
                          notes=notes)


def _median_spacing(grid):
    dx = np.linalg.norm(np.diff(grid, axis=1), axis=2)
    dy = np.linalg.norm(np.diff(grid, axis=0), axis=2)
    v = np.concatenate([dx[np.isfinite(dx)], dy[np.isfinite(dy)]])
    return float(np.median(v)) if v.size else 10.0


def _orientations(grid, board: BoardConfig):
    """The grid re-indexed (rows = inner_rows, cols = inner_cols) in every way it fits."""
    out = []
    for g in (grid, np.transpose(grid, (1, 0, 2))):
        if g.shape[:2] != (board.inner_rows, board.inner_cols):
            continue
        for fr in (False, True):
            for fc in (False, True):
                gg = g[::-1] if fr else g
                gg = gg[:, ::-1] if fc else gg
                out.append(np.ascontiguousarray(gg))
    return out


def _mirrored(g):
    """True if the board's x and y axes appear mirrored in the image (seen from behind)."""
    ax = np.nanmean(np.diff(g, axis=1).reshape(-1, 2), axis=0)
    ay = np.nanmean(np.diff(g, axis=0).reshape(-1, 2), axis=0)
    return ax[0] * ay[1] - ax[1] * ay[0] <= 0


def _x_axis_rightness(g):
    ax = np.nanmean(np.diff(g, axis=1).reshape(-1, 2), axis=0)
    return ax[0] / (np.linalg.norm(ax) + 1e-12)


def _pattern_fit(imgf, H, board: BoardConfig, per_square=6):
    """Residual of the image against a x albedo + b on sample points over the squares."""
    s = board.square_mm
    n_x = (board.inner_cols + 1) * per_square
    n_y = (board.inner_rows + 1) * per_square
    xs = (np.arange(n_x) + 0.5) / per_square * s - s
    ys = (np.arange(n_y) + 0.5) / per_square * s - s
    X, Y = np.meshgrid(xs, ys)
    alb = albedo(board, X, Y).ravel()
    p = cv2.perspectiveTransform(np.stack([X.ravel(), Y.ravel()], 1)[:, None].astype(
        np.float64), H)[:, 0]
    h, w = imgf.shape
    ok = (p[:, 0] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] >= 0) & (p[:, 1] <= h - 1)
    ok &= np.isfinite(alb)
    if ok.sum() < 20:
        return np.inf
    vals = cv2.remap(imgf, p[ok, 0].astype(np.float32)[None], p[ok, 1].astype(np.float32)[None],
                     cv2.INTER_LINEAR)[0]
    A = np.stack([alb[ok], np.ones(ok.sum())], 1)
    coef, *_ = np.linalg.lstsq(A, vals, rcond=None)
    if coef[0] == 0:
        return np.inf, 1.0
    return float(np.mean((A @ coef - vals) ** 2) / coef[0] ** 2), float(np.sign(coef[0]))
