"""Calibration board geometry: plain and marked checkerboards (DESIGN §2).

Board frame: origin at the first inner corner, x along the inner-corner columns, y along
the rows, z into the board (OpenCV's object-point convention, z = 0 on the board).
Inner corner (i, j), i < inner_cols, j < inner_rows, sits at (i * s, j * s, 0).

Squares are indexed (a, b), a = 0..inner_cols, b = 0..inner_rows; square (a, b) spans
x in [(a - 1) s, a s], y in [(b - 1) s, b s] and is black where (a + b) is even.
A one-square white margin surrounds the squares.

The marked board fills the left `marker_fill` fraction of one white square (a, b) =
`marker_square` with black. The marker breaks the board's symmetry, so every corner
gets the same identity in every camera whatever the orientation. A detector finds the
partly filled square, and renumbers the corners so that the marker lies at
`marker_square`.
"""

from __future__ import annotations

import numpy as np

from ..config import BoardConfig


def object_points(board: BoardConfig) -> np.ndarray:
    """Inner corners (N, 3) in the board frame, row-major (j outer, i inner), mm."""
    j, i = np.mgrid[0:board.inner_rows, 0:board.inner_cols]
    pts = np.stack([i.ravel() * board.square_mm, j.ravel() * board.square_mm,
                    np.zeros(i.size)], axis=-1)
    return pts.astype(np.float64)


def outline(board: BoardConfig):
    """(x0, y0, x1, y1): the board's extent (with margin) in the board frame, mm."""
    s = board.square_mm
    return (-2 * s, -2 * s, (board.inner_cols + 1) * s, (board.inner_rows + 1) * s)


def centre(board: BoardConfig) -> np.ndarray:
    x0, y0, x1, y1 = outline(board)
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])


def albedo(board: BoardConfig, x, y) -> np.ndarray:
    """Albedo at board coordinates (x, y) in mm; NaN off the board."""
    s = board.square_mm
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    a = np.floor(x / s).astype(np.int64) + 1
    b = np.floor(y / s).astype(np.int64) + 1
    on_squares = (a >= 0) & (a <= board.inner_cols) & (b >= 0) & (b <= board.inner_rows)
    black = on_squares & ((a + b) % 2 == 0)
    if board.kind == "marked_checkerboard":
        ma, mb = board.marker_square
        fx = x / s - (ma - 1)  # 0..1 across the marker square
        black |= (a == ma) & (b == mb) & (fx < board.marker_fill)
    out = np.where(black, board.black_albedo, board.white_albedo)
    x0, y0, x1, y1 = outline(board)
    off = (x < x0) | (x > x1) | (y < y0) | (y > y1)
    return np.where(off, np.nan, out)


def marker_is_valid(board: BoardConfig) -> bool:
    ma, mb = board.marker_square
    return (ma + mb) % 2 == 1 and 0 <= ma <= board.inner_cols and 0 <= mb <= board.inner_rows


def board_pose_candidates(board: BoardConfig, rng, *, distance_mm, max_tilt_deg, count,
                          square_on=False):
    """Random board poses (T_rig_board 4x4) facing the rig: centre at a random distance and
    lateral offset, tilted about a random in-plane axis, rolled by any angle (with
    `square_on`, within 10 deg of a quarter turn and offset farther out: a board's corner
    can then sit in an image corner). The caller keeps those the devices see whole."""
    from ..models import make_transform, rotation_xyz_deg

    out = []
    c_b = centre(board)
    rx, ry = (0.5, 0.375) if square_on else (0.35, 0.26)  # lateral offset / distance
    for _ in range(count):
        d = rng.uniform(*distance_mm)
        # lateral offsets reach the image corners, where the distortion terms are decided
        target = np.array([rng.uniform(-rx, rx) * d, rng.uniform(-ry, ry) * d, d])
        roll = (90.0 * rng.integers(4) + rng.uniform(-10, 10) if square_on
                else rng.uniform(-180, 180))
        tilt = rng.uniform(0.25, 1.0) * max_tilt_deg
        axis_ang = rng.uniform(0, 2 * np.pi)
        ax = np.array([np.cos(axis_ang), np.sin(axis_ang), 0.0])
        K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
        t = np.radians(tilt)
        R_tilt = np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K
        R = R_tilt @ rotation_xyz_deg(0, 0, roll)
        out.append(make_transform(R, target - R @ c_b))
    return out


# --------------------------------------------------------------------------- coverage

COVERAGE_GRID = (8, 6)  # the image grid (columns, rows) a board's coverage is counted in


def image_cells(uv, size, grid=COVERAGE_GRID) -> set:
    """The cells (column, row) of a `grid` over an image of `size` (width, height) that
    pixel positions `uv` (N, 2) fall in (those outside count in the nearest cell)."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    (w, h), (gx, gy) = size, grid
    cx = np.clip(np.floor(uv[:, 0] / w * gx), 0, gx - 1).astype(int)
    cy = np.clip(np.floor(uv[:, 1] / h * gy), 0, gy - 1).astype(int)
    return set(zip(cx.tolist(), cy.tolist()))


def coverage(uv, size, grid=COVERAGE_GRID) -> dict:
    """Where board corners `uv` (N, 2) reached in an image of `size`: `cells`, the share
    of the grid's cells holding one, and `reach`, the farthest from the image centre as a
    share of the half-diagonal (distortion beyond is extrapolated)."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    w, h = float(size[0]), float(size[1])
    half = np.hypot((w - 1) / 2, (h - 1) / 2)
    reach = (float(np.max(np.hypot(uv[:, 0] - (w - 1) / 2, uv[:, 1] - (h - 1) / 2))) / half
             if len(uv) else 0.0)
    return {"cells": len(image_cells(uv, size, grid)) / (grid[0] * grid[1]), "reach": reach}


def pick_covering(cells, covered, count) -> list:
    """Greedy cover: indices of up to `count` candidates, each in turn the one whose set
    `cells[i]` adds the most elements not yet `covered` (ties: the first); it stops early
    when no candidate adds any."""
    covered = set(covered)
    picked = []
    for _ in range(int(count)):
        gains = [len(c - covered) if i not in picked else -1 for i, c in enumerate(cells)]
        if not gains or max(gains) <= 0:
            break
        best = int(np.argmax(gains))
        picked.append(best)
        covered |= cells[best]
    return picked
