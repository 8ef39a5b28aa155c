"""The calibration's visual report, drawn with OpenCV (no plotting library needed).

Top: verdict and per-device figures. Middle: per-pose RMS bars for every device (the
MATLAB calibrator's view). Bottom: one panel per device with the image area, the corners
used (coverage, coloured by pose) and their residual vectors, magnified.
"""

from __future__ import annotations

import cv2
import numpy as np

_DEVICE_COLOURS = [(200, 120, 30), (40, 160, 40), (30, 60, 220), (160, 40, 160)]
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _pose_colour(i, n):
    hue = int(170 * i / max(1, n))
    c = cv2.cvtColor(np.uint8([[[hue, 200, 220]]]), cv2.COLOR_HSV2BGR)[0, 0]
    return tuple(int(v) for v in c)


def _text(img, s, xy, scale=0.5, colour=(20, 20, 20), thick=1):
    cv2.putText(img, s, (int(xy[0]), int(xy[1])), _FONT, scale, colour, thick, cv2.LINE_AA)


def report_image(cal, quality, observations, joint, pose_names, width=1400):
    """A BGR report image. `observations` are core.calibration.Observation, `joint` the
    joint fit's info (per-observation residuals)."""
    devs = list(quality["devices"])
    panel_h = 420
    bars_h = 300
    head_h = 50 + 22 * (len(devs) + len(quality["problems"]) + 1 + ("loop_closure" in quality))
    H = head_h + bars_h + panel_h
    img = np.full((H, width, 3), 255, np.uint8)
    # Header.
    v = quality["verdict"].upper()
    _text(img, f"turbid3d calibration: {v}", (15, 30), 0.8,
          (0, 140, 0) if v == "GOOD" else (0, 0, 210), 2)
    y = 55
    for p in quality["problems"]:
        _text(img, f"PROBLEM: {p}", (15, y), 0.5, (0, 0, 200))
        y += 22
    for i, d in enumerate(devs):
        s = quality["devices"][d]
        loo = s.get("leave_one_out_px")
        _text(img, f"{d}: RMS {s['rms_px']:.3f} px, model {s['distortion_model']}, "
                   f"{s['poses']} poses, {s['corners']} corners"
                   + (f", leave-one-pose-out {loo:.3f} px" if loo is not None else ""),
              (15, y), 0.5, _DEVICE_COLOURS[i % 4])
        y += 22
    if "loop_closure" in quality:
        lc = quality["loop_closure"]
        _text(img, f"loop closure cam1->projector->cam2 vs cam1->cam2: {lc['mm']:.3f} mm, "
                   f"{lc['deg']:.4f} deg", (15, y))
    # Per-pose RMS bars.
    top = head_h
    x0, x1 = 70, width - 20
    y0, y1 = top + 30, top + bars_h - 40
    _text(img, "per-pose reprojection RMS (px)", (x0, top + 18), 0.55)
    poses = sorted({p["view"] for p in joint["per_obs"]})
    vals = {(p["view"], p["device"]): p["rms"] for p in joint["per_obs"]}
    vmax = max([e for e in vals.values() if np.isfinite(e)] + [0.1]) * 1.15
    cv2.line(img, (x0, y1), (x1, y1), (0, 0, 0), 1)
    cv2.line(img, (x0, y0), (x0, y1), (0, 0, 0), 1)
    for t in np.linspace(0, vmax, 5):
        yy = int(y1 - (y1 - y0) * t / vmax)
        cv2.line(img, (x0 - 4, yy), (x0, yy), (0, 0, 0), 1)
        _text(img, f"{t:.2f}", (8, yy + 4), 0.4)
    slot = (x1 - x0) / max(1, len(poses))
    bw = max(2, int(slot * 0.8 / max(1, len(devs))))
    for k, v_ in enumerate(poses):
        for i, d in enumerate(devs):
            e = vals.get((v_, d))
            if e is None or not np.isfinite(e):
                continue
            xa = int(x0 + k * slot + slot * 0.1 + i * bw)
            cv2.rectangle(img, (xa, int(y1 - (y1 - y0) * e / vmax)), (xa + bw - 1, y1),
                          _DEVICE_COLOURS[i % 4], -1)
        label = pose_names[v_] if v_ < len(pose_names) else str(v_)
        _text(img, label[-10:], (int(x0 + k * slot + 2), y1 + 16), 0.35)
    for i, d in enumerate(devs):
        rms = quality["devices"][d]["rms_px"]
        yy = int(y1 - (y1 - y0) * rms / vmax)
        cv2.line(img, (x0, yy), (x1, yy), _DEVICE_COLOURS[i % 4], 1, cv2.LINE_AA)
    # Coverage and residual panels.
    top = head_h + bars_h
    pw = (width - 20 * (len(devs) + 1)) // max(1, len(devs))
    by_key = {(p["view"], p["device"]): p for p in joint["per_obs"]}
    for i, d in enumerate(devs):
        dev = cal.devices["cam1" if d == quality["reference"] else d]
        scale = min(pw / dev.width, (panel_h - 60) / dev.height)
        ox, oy = 20 + i * (pw + 20), top + 30
        cv2.rectangle(img, (ox, oy), (ox + int(dev.width * scale), oy + int(dev.height * scale)),
                      (0, 0, 0), 1)
        res_all = [by_key[(o.view, o.device)]["residuals"] for o in observations
                   if o.device == d and (o.view, o.device) in by_key]
        rmax = max([float(np.percentile(np.linalg.norm(r, axis=1), 95)) for r in res_all]
                   + [1e-3])
        mag = 0.06 * dev.width * scale / rmax  # 95th percentile residual = 6 % of the panel
        _text(img, f"{d}: corners by pose, residuals x{mag / scale:.0f}", (ox, oy - 10), 0.45,
              _DEVICE_COLOURS[i % 4])
        for o in observations:
            if o.device != d or (o.view, o.device) not in by_key:
                continue
            info = by_key[(o.view, o.device)]
            col = _pose_colour(poses.index(o.view) if o.view in poses else 0, len(poses))
            for (u, vv), r, kept in zip(o.pts, info["residuals"], info["kept"]):
                p = (int(ox + u * scale), int(oy + vv * scale))
                cv2.circle(img, p, 2, col if kept else (0, 0, 255), -1, cv2.LINE_AA)
                q = (int(p[0] + r[0] * mag), int(p[1] + r[1] * mag))
                cv2.line(img, p, q, (60, 60, 60) if kept else (0, 0, 255), 1, cv2.LINE_AA)
    return img
