"""Rig calibration: Zhang per device, distortion-model selection, pairwise stereo, and a
joint bundle adjustment of every device over every board pose (DESIGN §2).

Observations are board corners per (view, device): corner ids into
core.board.object_points and their pixel positions (camera px, or projector px for the
projector, an inverse camera). Steps:

1. Zhang (cv2.calibrateCameraExtended) per device, for each candidate distortion model
   in DISTORTION_MODELS; a leave-one-view-out error (fit on the other views, solvePnP on
   the left-out one) and physical sanity (radial distortion monotonic over the field the
   views cover, coefficients determined by the data) choose the model. Over-fitting,
   such as k2 ~ -27 from four views, is detected and the model falls back to fewer terms.
2. Outlier views (per device) are flagged with a reason and dropped.
3. Pairwise stereo (cv2.stereoCalibrateExtended, flags CALIB_FIX_INTRINSIC given
   explicitly) for every pair of devices: the paper's way, and the loop closure
   cam1 -> projector -> cam2 against cam1 -> cam2 checks their consistency.
4. Joint Levenberg-Marquardt over all intrinsics, distortion terms, device extrinsics
   (T_dev_ref) and board poses (T_ref_board), with corner outlier rejection; covariance
   from (J^T J)^-1 gives parameter uncertainties.
5. Leave-one-pose-out: refit without a pose, estimate that pose from the cameras, and
   predict every device's corners.

Pure numpy/OpenCV: no file I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .geometry import distort_normalized

#: Distortion models, simplest first: name -> indices of the free terms in k1 k2 p1 p2 k3.
DISTORTION_MODELS = {
    "none": (),
    "k1": (0,),
    "k1k2": (0, 1),
    "k1k2k3": (0, 1, 4),
    "k1k2p1p2": (0, 1, 2, 3),
    "k1k2p1p2k3": (0, 1, 2, 3, 4),
}
_TERM = ("k1", "k2", "p1", "p2", "k3")
#: a distortion term is determined by the data when it lies this many of its standard
#: deviations from 0 (`select_model`)
DETERMINED_SIGMA = 3.0
RADIAL_HIGHER = {1, 4}  # k2, k3: the terms `select_model` may add on their significance
_OPENCV_FIX = {0: cv2.CALIB_FIX_K1, 1: cv2.CALIB_FIX_K2, 4: cv2.CALIB_FIX_K3}


@dataclass
class Observation:
    view: int
    device: str
    ids: np.ndarray  # (M,) int, indices into the board's object points
    pts: np.ndarray  # (M, 2) px


@dataclass
class DeviceModel:
    name: str
    kind: str
    size: tuple  # (width, height)
    K: np.ndarray
    dist: np.ndarray  # (5,)
    model: str = "k1k2p1p2k3"


@dataclass
class CalibOptions:
    """models: candidate distortion models (names of DISTORTION_MODELS), or one name to
    force; loo_tolerance: a simpler model is preferred while its leave-one-out error is
    within this fraction of the best; outlier_factor / outlier_floor_px: a view is an
    outlier when its RMS exceeds both factor x the median and the floor;
    corner_sigma: corners beyond this many robust sigmas are dropped in the joint fit;
    min_corners: fewest usable corners for a (view, device) observation."""

    models: tuple = tuple(DISTORTION_MODELS)
    loo_tolerance: float = 0.02
    outlier_factor: float = 3.0
    outlier_floor_px: float = 0.5
    corner_sigma: float = 5.0
    min_corners: int = 8
    max_iterations: int = 60
    reference: str = "cam1"
    leave_one_out: bool = True
    view_weights: bool = True


@dataclass
class RigSolution:
    devices: dict  # name -> DeviceModel
    T_dev_ref: dict  # name -> 4x4 (maps reference-frame points into the device frame)
    T_ref_board: dict  # view -> 4x4
    report: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- helpers


def rodrigues(rvec):
    R, _ = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))
    return R


def to_T(rvec, tvec):
    T = np.eye(4)
    T[:3, :3] = rodrigues(rvec)
    T[:3, 3] = np.asarray(tvec, np.float64).ravel()
    return T


def from_T(T):
    rvec, _ = cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))
    return rvec.ravel(), T[:3, 3].copy()


def inv_T(T):
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def rotation_angle_deg(R):
    c = (np.trace(R) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def project_points(X, K, dist):
    """Points (N, 3) in the device frame -> (N, 2) px (OpenCV model, zero skew)."""
    x = X[:, 0] / X[:, 2]
    y = X[:, 1] / X[:, 2]
    xd, yd = distort_normalized(x, y, dist)
    return np.stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]], 1)


def opencv_flags(model: str) -> int:
    free = DISTORTION_MODELS[model]
    flags = 0
    for k, f in _OPENCV_FIX.items():
        if k not in free:
            flags |= f
    if 2 not in free:
        flags |= cv2.CALIB_ZERO_TANGENT_DIST
    return flags


def flag_names(flags: int) -> list:
    names = [n for n in dir(cv2) if n.startswith("CALIB_") and not n.startswith("CALIB_CB")
             and not n.startswith("CALIB_HAND") and not n.startswith("CALIB_ROBOT")]
    return sorted(n for n in names if getattr(cv2, n) and (flags & getattr(cv2, n))
                  == getattr(cv2, n) and bin(getattr(cv2, n)).count("1") == 1)


# --------------------------------------------------------------------------- Zhang


def zhang(obs: list, objp, size, model: str):
    """cv2.calibrateCameraExtended over one device's observations.

    Returns dict(K, dist, rvecs, tvecs, rms, per_view (list), std_intrinsics (dict),
    flags) or None when OpenCV fails."""
    objs = [objp[o.ids].astype(np.float32) for o in obs]
    imgs = [o.pts.astype(np.float32).reshape(-1, 1, 2) for o in obs]
    flags = opencv_flags(model)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        rms, K, dist, rvecs, tvecs, std_in, _std_ex, per_view = cv2.calibrateCameraExtended(
            objs, imgs, tuple(int(v) for v in size), None, None, flags=flags, criteria=crit)
    except cv2.error:
        return None
    dist = np.asarray(dist, np.float64).ravel()[:5]
    dist = np.pad(dist, (0, 5 - len(dist)))
    std_in = np.asarray(std_in, np.float64).ravel()
    std = {"fx": std_in[0], "fy": std_in[1], "cx": std_in[2], "cy": std_in[3]}
    for i, t in enumerate(_TERM):
        std[t] = std_in[4 + i] if 4 + i < len(std_in) else 0.0
    return {"K": K, "dist": dist, "rvecs": [np.ravel(r) for r in rvecs],
            "tvecs": [np.ravel(t) for t in tvecs], "rms": float(rms),
            "per_view": [float(v) for v in np.ravel(per_view)], "std": std, "flags": flags}


def pnp_rms(o: Observation, objp, K, dist):
    """Fit the board pose of one observation with solvePnP; RMS residual (px)."""
    ok, rvec, tvec = cv2.solvePnP(objp[o.ids].astype(np.float64), o.pts.astype(np.float64),
                                  K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return np.inf, None
    pred = project_points((rodrigues(rvec) @ objp[o.ids].T).T + tvec.ravel(), K, dist)
    return float(np.sqrt(np.mean(np.sum((pred - o.pts) ** 2, axis=1)))), to_T(rvec, tvec)


def radial_monotonic(dist, r_max) -> bool:
    """Whether r (1 + k1 r^2 + k2 r^4 + k3 r^6) increases on [0, r_max]."""
    k1, k2, _, _, k3 = dist
    r = np.linspace(0, r_max, 200)
    r2 = r * r
    deriv = 1 + 3 * k1 * r2 + 5 * k2 * r2 ** 2 + 7 * k3 * r2 ** 3
    return bool(np.all(deriv > 0.05))


def radial_cancellation(dist, r):
    """sum |k_i r^2i| / |sum k_i r^2i| at radius r: large when higher-order terms fight
    each other (the signature of over-fitting, e.g. k2 = -28 against k3 = +780)."""
    k1, k2, _, _, k3 = dist
    terms = np.array([k1 * r ** 2, k2 * r ** 4, k3 * r ** 6])
    net = abs(terms.sum())
    return float(np.abs(terms).sum() / max(net, 0.002))


def _field_radius(device_size, K):
    """Normalised radius of the image corners (the field distortion must be valid over)."""
    w, h = device_size
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], np.float64)
    x = (corners[:, 0] - K[0, 2]) / K[0, 0]
    y = (corners[:, 1] - K[1, 2]) / K[1, 1]
    return float(np.sqrt(x * x + y * y).max())


def select_model(obs: list, objp, size, options: CalibOptions, *, progress=None):
    """Fit every candidate model; choose by cross-validated error and sanity.

    The cross-validation leaves one view out (six folds at most: with many views every
    sixth view is left out together), fits the model on the rest and measures the held-out
    views' residual after solvePnP. Among the models that pass the sanity checks, the
    simplest whose error is within `loo_tolerance` of the best is chosen, or a richer sane
    one whose extra radial terms the data determine (DETERMINED_SIGMA) with an error
    within 0.001 px of it.

    Returns (chosen name, fits {name: zhang result + loo + sane + reasons}, notes)."""
    fits = {}
    names = [m for m in DISTORTION_MODELS if m in options.models]
    for name in names:
        fit = zhang(obs, objp, size, name)
        if fit is None:
            continue
        reasons = []
        # The field the calibration is valid over: the views' own corners (normalised).
        r_obs = 0.0
        for o in obs:
            x = (o.pts[:, 0] - fit["K"][0, 2]) / fit["K"][0, 0]
            y = (o.pts[:, 1] - fit["K"][1, 2]) / fit["K"][1, 1]
            r_obs = max(r_obs, float(np.sqrt(x * x + y * y).max()))
        r_field = _field_radius(size, fit["K"])
        if not radial_monotonic(fit["dist"], r_field):
            reasons.append(f"radial distortion folds back inside the image (r <= "
                           f"{r_field:.2f})")
        cancel = radial_cancellation(fit["dist"], r_field)
        if cancel > 3.0:
            reasons.append(f"radial terms cancel each other ({cancel:.1f}x their net effect at "
                           f"the image corner): over-fitted")
        for i in DISTORTION_MODELS[name]:
            v, s = fit["dist"][i], fit["std"][_TERM[i]]
            if i in (1, 4) and abs(v) > 1.0 and s > 0.5 * abs(v):
                reasons.append(f"{_TERM[i]} = {v:.3g} +- {s:.2g} is not determined by the data")
            elif abs(v) > 10:
                reasons.append(f"{_TERM[i]} = {v:.3g} is not a physical lens coefficient")
        loo = []
        if len(obs) >= 3 and options.leave_one_out:
            # Leave one view out, or (many views) leave every n-th view out: <= 6 refits.
            n_folds = min(len(obs), 6)
            for fold in range(n_folds):
                held = [o for k, o in enumerate(obs) if k % n_folds == fold]
                rest = [o for k, o in enumerate(obs) if k % n_folds != fold]
                f = zhang(rest, objp, size, name)
                for o in held:
                    loo.append(np.inf if f is None else pnp_rms(o, objp, f["K"], f["dist"])[0])
        fit.update(loo=loo, loo_rms=float(np.sqrt(np.mean(np.square(loo)))) if loo else np.nan,
                   sane=not reasons, reasons=reasons, r_observed=r_obs, r_field=r_field)
        fits[name] = fit
    if not fits:
        return None, fits, ["OpenCV could not calibrate with any distortion model"]
    notes = []
    sane = [n for n in names if n in fits and fits[n]["sane"]]
    pool = sane or [n for n in names if n in fits]
    if not sane:
        notes.append("no distortion model passed the sanity checks; using the best anyway")
    if len(obs) >= 3 and options.leave_one_out:
        err = "loo_rms"
        best = min(fits[n]["loo_rms"] for n in pool)
        chosen = next(n for n in pool if fits[n]["loo_rms"] <= best * (1 + options.loo_tolerance)
                      + 1e-3)
    else:
        err = "rms"
        best = min(fits[n]["rms"] for n in pool)
        chosen = next(n for n in pool if fits[n]["rms"] <= best * (1 + options.loo_tolerance))
    # The error over every corner is mostly the corners' noise and most corners lie near
    # the middle, so it barely sees the higher radial terms, which act towards the image's
    # corners: a richer sane model is taken when it adds only radial terms (k2, k3), the
    # data determine each, and its error is within 0.001 px of the simplest's (the demo
    # rig: k2 at 3.4-5.5 sigma takes the error at the image corners from 0.3-0.7 px to
    # ~0.1-0.25 px). Tangential terms are left to the error alone: a board that is not
    # flat can make them look determined (a review: p1, p2 at 3-4 sigma, corners worse).
    simplest = chosen
    for n in pool[pool.index(chosen) + 1:]:
        have, more = DISTORTION_MODELS[chosen], DISTORTION_MODELS[n]
        extra = [i for i in more if i not in have]
        f = fits[n]
        if (f["sane"] and set(have) <= set(more) and set(extra) <= RADIAL_HIGHER
                and f[err] <= fits[simplest][err] + 1e-3
                and all(abs(f["dist"][i]) >= DETERMINED_SIGMA * f["std"][_TERM[i]] > 0
                        for i in extra)):
            chosen = n
    if chosen != simplest:
        extra = [i for i in DISTORTION_MODELS[chosen] if i not in DISTORTION_MODELS[simplest]]
        notes.append(f"distortion model {chosen} rather than {simplest}: this device's own "
                     f"fit determines "
                     + ", ".join(f"{_TERM[i]} = {fits[chosen]['dist'][i]:.3g} +- "
                                 f"{fits[chosen]['std'][_TERM[i]]:.2g}" for i in extra)
                     + f" (>= {DETERMINED_SIGMA:g} sigma), which acts towards the image's "
                       f"corners, and its error is within 0.001 px")
    richest = names[-1]
    if richest in fits and richest != chosen:
        f = fits[richest]
        what = "leave-one-out error" if err == "loo_rms" else "error"
        why = "; ".join(f["reasons"]) if f["reasons"] else (
            f"its {what} {f[err]:.3f} px is no better than {fits[chosen][err]:.3f} px")
        notes.append(f"distortion model {richest} rejected ({why}); using {chosen}")
        if f["reasons"]:
            notes.append("over-fitted distortion detected: fell back to fewer terms")
    return chosen, fits, notes


# --------------------------------------------------------------------------- outliers


def outlier_views(per_view_rms: dict, options: CalibOptions) -> dict:
    """{view: reason} for views whose RMS is far above the others'."""
    if len(per_view_rms) < 3:
        return {}
    vals = np.array(list(per_view_rms.values()))
    med = float(np.median(vals))
    out = {}
    for v, e in per_view_rms.items():
        if e > options.outlier_factor * med and e > options.outlier_floor_px:
            out[v] = (f"reprojection RMS {e:.2f} px is more than {options.outlier_factor:g}x "
                      f"the median {med:.2f} px")
    return out


# --------------------------------------------------------------------------- stereo


def pairwise_stereo(obs_a, obs_b, objp, dev_a: DeviceModel, dev_b: DeviceModel):
    """cv2.stereoCalibrateExtended on the views both devices saw (intrinsics fixed at
    their Zhang values: flags = CALIB_FIX_INTRINSIC, given explicitly).

    Returns dict(T_b_a, rms, per_view, views) or None with fewer than 2 common views."""
    by_view_b = {o.view: o for o in obs_b}
    objs, ia, ib, views = [], [], [], []
    for oa in obs_a:
        ob = by_view_b.get(oa.view)
        if ob is None:
            continue
        common, xa, xb = np.intersect1d(oa.ids, ob.ids, return_indices=True)
        if len(common) < 6:
            continue
        objs.append(objp[common].astype(np.float32))
        ia.append(oa.pts[xa].astype(np.float32).reshape(-1, 1, 2))
        ib.append(ob.pts[xb].astype(np.float32).reshape(-1, 1, 2))
        views.append(oa.view)
    if len(views) < 2:
        return None
    flags = cv2.CALIB_FIX_INTRINSIC
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    out = cv2.stereoCalibrateExtended(objs, ia, ib, dev_a.K.copy(), dev_a.dist.copy(),
                                      dev_b.K.copy(), dev_b.dist.copy(), tuple(dev_a.size),
                                      np.eye(3), np.zeros((3, 1)), flags=flags, criteria=crit)
    rms, R, T, per_view = out[0], out[5], out[6], out[11]
    return {"T_b_a": _rt(R, T), "rms": float(rms), "views": views,
            "per_view": np.asarray(per_view, np.float64).reshape(len(views), -1).tolist(),
            "flags": flag_names(flags)}


def _rt(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def loop_closure(pairs: dict, a: str, b: str, c: str):
    """Compare T_c_a with T_c_b @ T_b_a (pairwise). Returns (mm, deg) or None."""
    def get(x, y):  # T_y_x
        if (x, y) in pairs and pairs[(x, y)]:
            return pairs[(x, y)]["T_b_a"]
        if (y, x) in pairs and pairs[(y, x)]:
            return inv_T(pairs[(y, x)]["T_b_a"])
        return None
    T_ca, T_ba, T_cb = get(a, c), get(a, b), get(b, c)
    if T_ca is None or T_ba is None or T_cb is None:
        return None
    D = inv_T(T_ca) @ (T_cb @ T_ba)
    return float(np.linalg.norm(D[:3, 3])), rotation_angle_deg(D[:3, :3])


# --------------------------------------------------------------------------- joint BA


class _Problem:
    """Parameter packing and residuals of the joint refinement."""

    def __init__(self, devices: dict, reference: str, obs: list, objp):
        self.names = list(devices)
        self.reference = reference
        self.devices = devices
        self.views = sorted({o.view for o in obs})
        self.obs = obs
        self.objp = objp
        # Layout.
        self.slices = {}
        n = 0
        for d in self.names:
            free = DISTORTION_MODELS[devices[d].model]
            self.slices[("intr", d)] = slice(n, n + 4 + len(free))
            n += 4 + len(free)
        for d in self.names:
            if d != reference:
                self.slices[("ext", d)] = slice(n, n + 6)
                n += 6
        for v in self.views:
            self.slices[("pose", v)] = slice(n, n + 6)
            n += 6
        self.n = n
        # Flattened observations.
        self.o_dev = np.concatenate([np.full(len(o.ids), self.names.index(o.device))
                                     for o in obs])
        self.o_view = np.concatenate([np.full(len(o.ids), self.views.index(o.view))
                                      for o in obs])
        self.X = np.concatenate([objp[o.ids] for o in obs])
        self.uv = np.concatenate([o.pts for o in obs])
        self.weight = np.ones(len(self.uv))

    def pack(self, T_dev_ref: dict, T_ref_board: dict) -> np.ndarray:
        p = np.zeros(self.n)
        for d in self.names:
            dev = self.devices[d]
            free = DISTORTION_MODELS[dev.model]
            p[self.slices[("intr", d)]] = np.concatenate(
                [[dev.K[0, 0], dev.K[1, 1], dev.K[0, 2], dev.K[1, 2]], dev.dist[list(free)]])
            if d != self.reference:
                r, t = from_T(T_dev_ref[d])
                p[self.slices[("ext", d)]] = np.concatenate([r, t])
        for v in self.views:
            r, t = from_T(T_ref_board[v])
            p[self.slices[("pose", v)]] = np.concatenate([r, t])
        return p

    def unpack(self, p):
        devices, T_dev_ref, T_ref_board = {}, {}, {}
        for d in self.names:
            dev = self.devices[d]
            q = p[self.slices[("intr", d)]]
            dist = np.zeros(5)
            dist[list(DISTORTION_MODELS[dev.model])] = q[4:]
            K = np.array([[q[0], 0, q[2]], [0, q[1], q[3]], [0, 0, 1.0]])
            devices[d] = DeviceModel(d, dev.kind, dev.size, K, dist, dev.model)
            T_dev_ref[d] = np.eye(4) if d == self.reference else to_T(
                p[self.slices[("ext", d)]][:3], p[self.slices[("ext", d)]][3:])
        for v in self.views:
            q = p[self.slices[("pose", v)]]
            T_ref_board[v] = to_T(q[:3], q[3:])
        return devices, T_dev_ref, T_ref_board

    def state(self, p):
        """Per-device and per-view arrays that the projection gathers from."""
        nd, nv = len(self.names), len(self.views)
        st = {"Rd": np.zeros((nd, 3, 3)), "td": np.zeros((nd, 3)), "intr": np.zeros((nd, 4)),
              "dist": np.zeros((nd, 5)), "Rv": np.zeros((nv, 3, 3)), "tv": np.zeros((nv, 3))}
        for i, d in enumerate(self.names):
            self._set_intr(st, i, p[self.slices[("intr", d)]])
            if d == self.reference:
                st["Rd"][i] = np.eye(3)
            else:
                e = p[self.slices[("ext", d)]]
                st["Rd"][i] = _rodrigues_np(e[:3])
                st["td"][i] = e[3:]
        for j, v in enumerate(self.views):
            q = p[self.slices[("pose", v)]]
            st["Rv"][j] = _rodrigues_np(q[:3])
            st["tv"][j] = q[3:]
        return st

    def _set_intr(self, st, i, q):
        st["intr"][i] = q[:4]
        st["dist"][i] = 0
        st["dist"][i, list(DISTORTION_MODELS[self.devices[self.names[i]].model])] = q[4:]

    def _project(self, st, idx=None):
        sel = slice(None) if idx is None else idx
        ov, od, X = self.o_view[sel], self.o_dev[sel], self.X[sel]
        Xr = np.einsum("nij,nj->ni", st["Rv"][ov], X) + st["tv"][ov]
        Xd = np.einsum("nij,nj->ni", st["Rd"][od], Xr) + st["td"][od]
        x = Xd[:, 0] / Xd[:, 2]
        y = Xd[:, 1] / Xd[:, 2]
        xd, yd = distort_normalized(x, y, st["dist"][od].T)
        it = st["intr"][od]
        return np.stack([it[:, 0] * xd + it[:, 2], it[:, 1] * yd + it[:, 3]], 1)

    def predict(self, p):
        return self._project(self.state(p))

    def residuals(self, p):
        return ((self.predict(p) - self.uv) * self.weight[:, None]).ravel()

    def jacobian(self, p, r0):
        """Forward differences, re-projecting only the points a parameter moves."""
        J = np.zeros((len(r0), self.n))
        st0 = self.state(p)
        base = self._project(st0)
        if not hasattr(self, "_idx"):
            self._idx = {}
            for i, d in enumerate(self.names):
                self._idx[("dev", d)] = np.nonzero(self.o_dev == i)[0]
            for j, v in enumerate(self.views):
                self._idx[("pose", v)] = np.nonzero(self.o_view == j)[0]
        w = self.weight
        for key, sl in self.slices.items():
            kind, name = key
            idx = self._idx[("pose", name) if kind == "pose" else ("dev", name)]
            if idx.size == 0:
                continue
            rows = np.stack([2 * idx, 2 * idx + 1], 1).ravel()
            for j in range(sl.start, sl.stop):
                h = 1e-6 * max(1.0, abs(p[j]))
                q = p[sl].copy()
                q[j - sl.start] += h
                st = {k: v.copy() if k in _TOUCH[kind] else v for k, v in st0.items()}
                if kind == "intr":
                    self._set_intr(st, self.names.index(name), q)
                elif kind == "ext":
                    i = self.names.index(name)
                    st["Rd"][i] = _rodrigues_np(q[:3])
                    st["td"][i] = q[3:]
                else:
                    k = self.views.index(name)
                    st["Rv"][k] = _rodrigues_np(q[:3])
                    st["tv"][k] = q[3:]
                d = (self._project(st, idx) - base[idx]) * (w[idx, None] / h)
                J[rows, j] = d.ravel()
        return J


_TOUCH = {"intr": ("intr", "dist"), "ext": ("Rd", "td"), "pose": ("Rv", "tv")}


def _rodrigues_np(r):
    th = np.linalg.norm(r)
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx


def levenberg_marquardt(problem: _Problem, p0, max_iterations=60, tol=1e-10):
    p = p0.copy()
    r = problem.residuals(p)
    cost = float(r @ r)
    lam = 1e-3
    it = 0
    J = problem.jacobian(p, r)
    for it in range(max_iterations):
        JtJ = J.T @ J
        g = J.T @ r
        diag = np.diag(JtJ).copy()
        diag[diag <= 0] = 1e-12
        improved = False
        for _ in range(12):
            A = JtJ + lam * np.diag(diag)
            try:
                step = -np.linalg.solve(A, g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            q = p + step
            rq = problem.residuals(q)
            cq = float(rq @ rq)
            if np.isfinite(cq) and cq < cost:
                rel = (cost - cq) / max(cost, 1e-300)
                p, r, cost = q, rq, cq
                lam = max(lam / 3, 1e-9)
                improved = True
                break
            lam *= 4
        if not improved or rel < tol:
            break
        J = problem.jacobian(p, r)
    J = problem.jacobian(p, r)
    return p, r, J, it + 1


def joint_refine(devices: dict, T_dev_ref: dict, T_ref_board: dict, obs: list, objp,
                 options: CalibOptions):
    """Bundle-adjust everything; drop corner outliers once and refit.

    Returns (devices, T_dev_ref, T_ref_board, info dict with residuals per observation,
    covariance-based standard deviations, dropped corners, iterations)."""
    prob = _Problem(devices, options.reference, obs, objp)
    p0 = prob.pack(T_dev_ref, T_ref_board)
    p, r, J, iters = levenberg_marquardt(prob, p0, options.max_iterations)
    # Corner outliers: beyond corner_sigma robust sigmas of their device's residuals.
    res = np.linalg.norm(r.reshape(-1, 2), axis=1)
    drop = np.zeros(len(res), bool)
    for i in range(len(prob.names)):
        m = prob.o_dev == i
        if m.sum() < 10:
            continue
        sigma = 1.4826 * np.median(res[m]) / np.sqrt(np.log(4))  # Rayleigh -> per axis
        drop |= m & (res > max(options.corner_sigma * sigma * 1.5, 0.3))
    keep0 = ~drop
    w = keep0.astype(np.float64)
    if options.view_weights:
        # Views differ in corner noise (near boards, blur, scatter): weight each
        # (view, device) by its own residual level relative to the device's median.
        key = prob.o_view * len(prob.names) + prob.o_dev
        for i in range(len(prob.names)):
            m_dev = (prob.o_dev == i) & keep0
            if not m_dev.any():
                continue
            per_view = {}
            for k in np.unique(key[m_dev]):
                sel = m_dev & (key == k)
                per_view[k] = np.sqrt(np.mean(res[sel] ** 2))
            med = np.median(list(per_view.values()))
            for k, e in per_view.items():
                w[(key == k) & keep0] = np.clip(med / max(e, 1e-9), 0.3, 3.0)
    if drop.any() or options.view_weights:
        prob.weight = w
        p, r, J, more = levenberg_marquardt(prob, p, options.max_iterations)
        iters += more
    keep = prob.weight > 0
    m_eff = 2 * int(keep.sum())
    dof = max(1, m_eff - prob.n)
    sse = float(r @ r)
    sigma2 = sse / dof
    Jk = J[np.repeat(keep, 2)]
    try:
        cov = np.linalg.inv(Jk.T @ Jk) * sigma2
    except np.linalg.LinAlgError:
        cov = np.full((prob.n, prob.n), np.nan)
    devs, T_d, T_b = prob.unpack(p)
    std = {}
    for d in prob.names:
        s = np.sqrt(np.clip(np.diag(cov)[prob.slices[("intr", d)]], 0, None))
        entry = {"fx": s[0], "fy": s[1], "cx": s[2], "cy": s[3]}
        for i, k in enumerate(DISTORTION_MODELS[devs[d].model]):
            entry[_TERM[k]] = s[4 + i]
        if d != prob.reference:
            sl = prob.slices[("ext", d)]
            se = np.sqrt(np.clip(np.diag(cov)[sl], 0, None))
            entry["rotation_deg"] = float(np.degrees(np.linalg.norm(se[:3])))
            # Translation of the device centre in the reference frame (mm).
            Tinv = inv_T(T_d[d])
            Jc = _centre_jacobian(p[sl])
            cc = Jc @ cov[sl, sl] @ Jc.T
            entry["centre_mm"] = np.sqrt(np.clip(np.diag(cc), 0, None)).tolist()
            entry["baseline_mm"] = float(np.sqrt(max(0.0, float(
                Tinv[:3, 3] @ cc @ Tinv[:3, 3]) / max(1e-12, float(Tinv[:3, 3] @ Tinv[:3, 3])))))
        std[d] = {k: float(v) if not isinstance(v, list) else v for k, v in entry.items()}
    pred = prob.predict(p)
    per_obs = []
    start = 0
    for o in obs:
        n = len(o.ids)
        e = np.linalg.norm(pred[start:start + n] - o.pts, axis=1)
        k = keep[start:start + n]
        per_obs.append({"view": o.view, "device": o.device, "rms": float(np.sqrt(np.mean(
            e[k] ** 2))) if k.any() else np.nan, "n": int(k.sum()), "dropped": int((~k).sum()),
            "residuals": (pred[start:start + n] - o.pts), "kept": k})
        start += n
    info = {"iterations": iters, "std": std, "per_obs": per_obs, "sigma_px": float(
        np.sqrt(sigma2)), "dropped_corners": int(drop.sum()), "n_params": prob.n,
        "n_residuals": m_eff}
    return devs, T_d, T_b, info


def _centre_jacobian(e):
    """d(centre of the device in the reference frame) / d(rvec, tvec) of T_dev_ref."""
    def centre(q):
        T = to_T(q[:3], q[3:])
        return inv_T(T)[:3, 3]
    c0 = centre(e)
    J = np.zeros((3, 6))
    for j in range(6):
        q = e.copy()
        h = 1e-7 * max(1.0, abs(q[j]))
        q[j] += h
        J[:, j] = (centre(q) - c0) / h
    return J


# --------------------------------------------------------------------------- pipeline


def initial_extrinsics(zhang_poses: dict, reference: str, names: list):
    """T_dev_ref from per-device board poses (median over shared views) and T_ref_board
    per view (from the reference, else from another device through its extrinsic)."""
    T_dev_ref = {reference: np.eye(4)}
    ref_poses = zhang_poses.get(reference, {})
    for d in names:
        if d == reference:
            continue
        cands = [zhang_poses[d][v] @ inv_T(ref_poses[v]) for v in zhang_poses.get(d, {})
                 if v in ref_poses]
        if not cands:
            return None, None
        T_dev_ref[d] = _average_T(cands)
    T_ref_board = {}
    views = sorted({v for d in names for v in zhang_poses.get(d, {})})
    for v in views:
        if v in ref_poses:
            T_ref_board[v] = ref_poses[v]
            continue
        for d in names:
            if v in zhang_poses.get(d, {}):
                T_ref_board[v] = inv_T(T_dev_ref[d]) @ zhang_poses[d][v]
                break
    return T_dev_ref, T_ref_board


def _average_T(Ts):
    Rs = np.array([T[:3, :3] for T in Ts])
    U, _, Vt = np.linalg.svd(Rs.sum(axis=0))
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    t = np.median(np.array([T[:3, 3] for T in Ts]), axis=0)
    return _rt(R, t)


def solve_rig(devices: dict, obs: list, objp, options: CalibOptions):
    """From initial device models (K/dist/model set by Zhang) and observations to the
    refined rig (no outlier handling here: the caller filters views first)."""
    names = list(devices)
    poses = {d: {} for d in names}
    for o in obs:
        dev = devices[o.device]
        ok, rvec, tvec = cv2.solvePnP(objp[o.ids].astype(np.float64), o.pts.astype(np.float64),
                                      dev.K, dev.dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if ok:
            poses[o.device][o.view] = to_T(rvec, tvec)
    T_dev_ref, T_ref_board = initial_extrinsics(poses, options.reference, names)
    if T_dev_ref is None:
        return None
    obs = [o for o in obs if o.view in T_ref_board]
    devs, T_d, T_b, info = joint_refine(devices, T_dev_ref, T_ref_board, obs, objp, options)
    return RigSolution(devs, T_d, T_b, {"joint": info})


def leave_one_pose_out(sol: RigSolution, obs: list, objp, options: CalibOptions):
    """For each pose: refit without it, estimate its board pose from the cameras' corners
    (jointly, devices fixed) and predict every device's corners. Returns
    {view: {device: rms px}}, {device: overall rms} and each refit's focal lengths
    {device: [(fx, fy), ...]} (for `jackknife_focal_rel_std`)."""
    views = sorted({o.view for o in obs})
    if len(views) < 3:
        return {}, {}, {}
    out = {}
    sq = {}
    focal = {}
    for v in views:
        rest = [o for o in obs if o.view != v]
        held = [o for o in obs if o.view == v]
        if len({o.view for o in rest}) < 2:
            continue
        # The refit starts from the full solution: few iterations are needed.
        prob = _Problem(sol.devices, options.reference, rest, objp)
        T_b = {w: T for w, T in sol.T_ref_board.items() if w != v}
        try:
            p0 = prob.pack(sol.T_dev_ref, T_b)
        except KeyError:
            continue
        p, _, _, _ = levenberg_marquardt(prob, p0, 15)
        devs, T_d, _ = prob.unpack(p)
        for d, m in devs.items():
            focal.setdefault(d, []).append((float(m.K[0, 0]), float(m.K[1, 1])))
        cams = [o for o in held if devs[o.device].kind == "camera"] or held[:1]
        T = _pose_from(cams, devs, T_d, objp)
        if T is None:
            continue
        out[v] = {}
        for o in held:
            X = (T_d[o.device] @ T)[:3]
            Xd = objp[o.ids] @ X[:, :3].T + X[:, 3]
            e = np.linalg.norm(project_points(Xd, devs[o.device].K, devs[o.device].dist)
                               - o.pts, axis=1)
            out[v][o.device] = float(np.sqrt(np.mean(e ** 2)))
            sq.setdefault(o.device, []).append(e ** 2)
    overall = {d: float(np.sqrt(np.mean(np.concatenate(s)))) for d, s in sq.items()}
    return out, overall, focal


def jackknife_focal_rel_std(folds, fx, fy) -> float | None:
    """The delete-one jackknife's standard deviation of the focal lengths, each over its
    own value (`fx`, `fy`; a projector's differ when its pixels are not square):
    sqrt((n - 1) / n * sum((f_i - mean)^2)) over the n refits without one pose each
    (`folds`: [(fx, fy), ...]), the larger of the two. Unlike sigma^2 (J^T J)^-1, which
    takes every corner's error as independent, it sees errors shared by a pose's corners
    (a whole board's worth of the same rendering or detection bias), as a pose is what it
    leaves out. None for fewer than 3 refits."""
    f = np.asarray(folds, np.float64).reshape(-1, 2)
    n = len(f)
    if n < 3:
        return None
    sd = np.sqrt((n - 1) / n * np.sum((f - f.mean(axis=0)) ** 2, axis=0))
    return float(max(sd[0] / fx, sd[1] / fy))


def _pose_from(obs, devs, T_d, objp):
    """T_ref_board fitted to the given observations (devices fixed), by LM over 6 dof."""
    o0 = obs[0]
    ok, rvec, tvec = cv2.solvePnP(objp[o0.ids].astype(np.float64), o0.pts.astype(np.float64),
                                  devs[o0.device].K, devs[o0.device].dist)
    if not ok:
        return None
    T0 = inv_T(T_d[o0.device]) @ to_T(rvec, tvec)
    if len(obs) == 1:
        return T0
    r0, t0 = from_T(T0)
    q = np.concatenate([r0, t0])

    def resid(q):
        T = to_T(q[:3], q[3:])
        rs = []
        for o in obs:
            X = (T_d[o.device] @ T)[:3]
            Xd = objp[o.ids] @ X[:, :3].T + X[:, 3]
            rs.append((project_points(Xd, devs[o.device].K, devs[o.device].dist)
                       - o.pts).ravel())
        return np.concatenate(rs)

    for _ in range(10):
        r = resid(q)
        J = np.zeros((len(r), 6))
        for j in range(6):
            qq = q.copy()
            h = 1e-7 * max(1, abs(q[j]))
            qq[j] += h
            J[:, j] = (resid(qq) - r) / h
        step = -np.linalg.lstsq(J, r, rcond=None)[0]
        q = q + step
        if np.linalg.norm(step) < 1e-9:
            break
    return to_T(q[:3], q[3:])


def rectification(dev_a: DeviceModel, dev_b: DeviceModel, T_b_a):
    """cv2.stereoRectify for a camera pair (zero disparity at infinity, alpha 0)."""
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(dev_a.K, dev_a.dist, dev_b.K, dev_b.dist,
                                                tuple(dev_a.size), T_b_a[:3, :3],
                                                T_b_a[:3, 3].reshape(3, 1),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    return {"R1": R1, "R2": R2, "P1": P1, "P2": P2, "Q": Q,
            "doc": "cv2.stereoRectify (CALIB_ZERO_DISPARITY, alpha 0): R1/R2 rotate camera "
                   "a/b into the common rectified frame, P1/P2 project into it"}
