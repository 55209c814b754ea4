"""Court detection in one frame, after Farin et al. (2003/2004).

1. White-line pixels: bright, thin structures. A pixel is a line pixel when it is whiter by a
   margin than both pixels `tau` away horizontally, or both vertically (a line thinner than 2 tau
   passes, a bright wall or shirt does not), and its local structure is line-like (the structure
   tensor has one dominant direction), which removes text and texture.
2. Hough lines on that mask, merged into distinct lines and refitted to their pixels, split into
   roughly horizontal (baselines, service lines) and the other (side and centre lines).
3. Model search: every ordered pair of horizontal image lines against every ordered pair of
   horizontal court lines, times the same for the other direction, gives a homography from four
   line intersections (hypotheses with the court mirrored, upside down or tiny are dropped). All
   are scored at once (batched) by Farin's measure: image pixels of the projected court lines on
   white minus half of those off white. The best distinct few become cameras, are refined on the
   line pixels (tennislab.video.calibration.refine_camera) and re-scored; `fit_is_good` then
   decides whether the frame shows a court at all.

Before the search, the side/centre-line candidates are filtered to those through one common
vanishing point, and baseline/service-line candidates are ranked by their length between the
outermost side lines, which keeps stands, fences and boards out of the combinatorics.
"""

from __future__ import annotations

import dataclasses
import itertools

import cv2
import numpy as np

from tennislab.court import geometry as g
from tennislab.video.calibration import FIT_LINES, PinholeCamera, camera_from_homography, refine_camera


@dataclasses.dataclass
class CourtDetectionConfig:
    """Thresholds are for a 1080-line frame; pixel sizes scale with the frame height."""

    line_offset_px: float = 8.0
    """tau: how far (px) either side the surround is sampled; a bit more than the widest line"""
    min_contrast: float = 20.0
    """how much whiter (grey levels of min(R, G, B)) than both sides a line pixel must be"""
    min_whiteness: float = 80.0
    """line pixels have all of R, G, B at least this high"""
    min_coherence: float = 0.5
    """structure-tensor coherence (0 isotropic .. 1 one direction) a line pixel needs"""
    hough_min_length_px: float = 60.0
    max_lines_per_family: int = 10
    """the longest this many horizontal and other lines enter the combinatorial search"""
    horizontal_max_angle_deg: float = 25.0
    """image lines within this angle of horizontal are candidates for baselines/service lines"""
    candidates_refined: int = 24
    """best-scoring distinct hypotheses refined on the line pixels before the final choice"""
    min_support: float = 0.55
    """a fit is accepted when this fraction of the visible court-line samples lands on white"""
    min_lines_supported: int = 5
    """... and at least this many court lines are each at least half supported"""
    fit_distortion: bool = False
    """also fit radial lens distortion (wide-angle fixed cameras; a broadcast zoom lens has next to
    none, and P cannot carry it, so it is off by default)"""
    max_line_pixels: int = 40000
    """line pixels used by the refinement (evenly subsampled beyond this)"""


@dataclasses.dataclass(frozen=True)
class FrameLines:
    """What one frame offers for fitting: its white-line mask and that mask's pixel coordinates."""

    mask: np.ndarray         # (H, W) bool
    support_mask: np.ndarray  # (H, W) bool, mask dilated by a pixel for scoring tolerance
    search_mask: np.ndarray   # (H, W) bool, dilated by a few pixels for the rough line hypotheses
    pixels: np.ndarray       # (N, 2) float (u, v) of line pixels, subsampled
    scale: float             # frame height / 1080


@dataclasses.dataclass(frozen=True)
class CourtFit:
    camera: PinholeCamera
    support: float           # fraction of visible court-line samples on white pixels
    lines_supported: int     # court lines at least half supported
    rms_px: float            # robust RMS of line-pixel distances after refinement
    score: float             # court-line samples on white minus half of those visible but off white


def white_line_mask(image: np.ndarray, config: CourtDetectionConfig, coherence: bool = True) -> np.ndarray:
    """Boolean (H, W) mask of court-line candidate pixels in an RGB uint8 image.

    The test runs on whiteness, the smallest of R, G and B: paint raises all three channels, while
    a coloured surface (clay, a green or blue court, a red shirt) is low in at least one, so a faint
    line on clay still stands out and a bright coloured stripe does not."""
    scale = image.shape[0] / 1080.0
    white = np.minimum(np.minimum(image[..., 0], image[..., 1]), image[..., 2]).astype(np.int16)
    tau = max(2, int(round(config.line_offset_px * scale)))
    c = config.min_contrast
    pad = np.pad(white, tau, mode="edge")
    h, w = white.shape
    left, right = pad[tau:tau + h, :w], pad[tau:tau + h, 2 * tau:]
    up, down = pad[:h, tau:tau + w], pad[2 * tau:, tau:tau + w]
    thin = ((white - left > c) & (white - right > c)) | ((white - up > c) & (white - down > c))
    mask = thin & (white >= config.min_whiteness)
    if coherence and config.min_coherence > 0:
        mask &= _coherence(white.astype(np.float32), scale) >= config.min_coherence
    return mask


def _coherence(lum: np.ndarray, scale: float) -> np.ndarray:
    """Structure-tensor coherence ((l1 - l2) / (l1 + l2))^2 over a window of a few pixels."""
    gx = cv2.Sobel(lum, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(lum, cv2.CV_32F, 0, 1, ksize=3)
    k = 2 * max(2, int(round(4 * scale))) + 1
    jxx = cv2.boxFilter(gx * gx, -1, (k, k))
    jyy = cv2.boxFilter(gy * gy, -1, (k, k))
    jxy = cv2.boxFilter(gx * gy, -1, (k, k))
    num = (jxx - jyy) ** 2 + 4 * jxy**2
    den = (jxx + jyy) ** 2 + 1e-3
    return num / den


def frame_lines(image: np.ndarray, config: CourtDetectionConfig, coherence: bool = True,
                max_pixels: int | None = None) -> FrameLines:
    """The white-line mask of a frame and the pixels the refinement fits to.

    Without the coherence test the mask is cheaper and keeps text and texture; that is fine for
    refining a camera that is already close (pixels far from the projected court lines are never
    associated) but not for the full search."""
    mask = white_line_mask(image, config, coherence)
    scale = image.shape[0] / 1080.0
    support = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    r = max(1, int(round(3 * scale)))
    search = cv2.dilate(mask.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)).astype(bool)
    v, u = np.nonzero(mask)
    step = max(1, int(np.ceil(len(u) / (max_pixels or config.max_line_pixels))))
    pixels = np.stack([u[::step], v[::step]], axis=1).astype(float)
    return FrameLines(mask, support, search, pixels, scale)


def detect_image_lines(lines: FrameLines, config: CourtDetectionConfig) -> tuple[np.ndarray, np.ndarray]:
    """Distinct straight lines in the mask as unit-normal homogeneous vectors (a, b, c), a u + b v + c = 0,
    split into (horizontal-ish, other), each in image order (top to bottom, left to right)."""
    scale = lines.scale
    mask8 = lines.mask.astype(np.uint8) * 255
    min_len = config.hough_min_length_px * scale
    segs = cv2.HoughLinesP(mask8, 1, np.pi / 720, threshold=int(min_len * 0.6), minLineLength=min_len,
                           maxLineGap=max(3.0, 10.0 * scale))
    if segs is None:
        return np.zeros((0, 3)), np.zeros((0, 3))
    segs = segs[:, 0].astype(float)
    lengths = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
    order = np.argsort(-lengths)
    segs, lengths = segs[order], lengths[order]
    clusters: list[list[int]] = []
    cluster_lines: list[np.ndarray] = []
    tol = max(3.0, 6.0 * scale)
    max_cos = np.cos(np.radians(1.0))
    for i, (x1, y1, x2, y2) in enumerate(segs):
        placed = False
        direction = np.array([x2 - x1, y2 - y1]) / max(lengths[i], 1e-9)
        for k, line in enumerate(cluster_lines):
            d1 = abs(line @ (x1, y1, 1.0))
            d2 = abs(line @ (x2, y2, 1.0))
            parallel = abs(direction @ (-line[1], line[0])) > max_cos
            if d1 < tol and d2 < tol and parallel:
                clusters[k].append(i)
                placed = True
                break
        if not placed:
            clusters.append([i])
            cluster_lines.append(_line_through((x1, y1), (x2, y2)))
    refined, support = [], []
    for members, line in zip(clusters, cluster_lines):
        pts = segs[members].reshape(-1, 2)
        line = _refit_line(lines.pixels, line, pts, max(1.5, 3.0 * scale))
        refined.append(line)
        support.append(lengths[members].sum())
    refined, support = np.array(refined), np.array(support)
    angle = np.degrees(np.arctan2(np.abs(refined[:, 0]), np.abs(refined[:, 1])))  # angle of the line from horizontal
    horizontal = angle < config.horizontal_max_angle_deg
    others = ~horizontal & _through_vanishing_point(refined, support, ~horizontal, 0.01 * lines.mask.shape[0])
    v_idx = np.nonzero(others)[0]
    v_idx = v_idx[np.argsort(-support[v_idx])][: config.max_lines_per_family]
    h_idx = np.nonzero(horizontal)[0]
    h_support = _support_between(segs, clusters, h_idx, refined[v_idx]) if len(v_idx) >= 2 else support[h_idx]
    h_idx = h_idx[np.argsort(-h_support)][: config.max_lines_per_family]
    height, width = lines.mask.shape
    h_lines, v_lines = refined[h_idx], refined[v_idx]
    # The search pairs lines in image order: horizontals top to bottom (v at the centre column),
    # the others left to right where they are furthest apart, on the bottom row (their vanishing
    # point lies up the image, beyond the far baseline).
    h_lines = h_lines[np.argsort(-(h_lines[:, 0] * width / 2 + h_lines[:, 2]) / h_lines[:, 1])]
    v_lines = v_lines[np.argsort(-(v_lines[:, 1] * height + v_lines[:, 2]) / v_lines[:, 0])]
    return h_lines, v_lines


def _support_between(segs: np.ndarray, clusters: list[list[int]], h_idx: np.ndarray, verticals: np.ndarray) -> np.ndarray:
    """Length of each horizontal cluster's segments that lies between the outermost side-line candidates.

    Baselines and service lines end on the sidelines, whereas stands, fences and boards run on past
    them; counting only the part between the sidelines ranks the court's own lines first."""
    out = np.zeros(len(h_idx))
    for k, i in enumerate(h_idx):
        seg = segs[clusters[i]]
        y_mid = seg[:, [1, 3]].mean()
        # x where each vertical line crosses this height: a u + b v + c = 0
        with np.errstate(divide="ignore", invalid="ignore"):
            xs = -(verticals[:, 1] * y_mid + verticals[:, 2]) / verticals[:, 0]
        xs = xs[np.isfinite(xs)]
        if len(xs) < 2:
            continue
        lo, hi = xs.min(), xs.max()
        x1, x2 = np.minimum(seg[:, 0], seg[:, 2]), np.maximum(seg[:, 0], seg[:, 2])
        overlap = np.clip(np.minimum(x2, hi) - np.maximum(x1, lo), 0.0, None)
        out[k] = (overlap * np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) / np.maximum(x2 - x1, 1e-9)).sum()
    return out


def _through_vanishing_point(lines: np.ndarray, support: np.ndarray, family: np.ndarray, tol_px: float) -> np.ndarray:
    """Which lines of `family` pass near the vanishing point most of the family's support agrees on.

    The court's side and centre lines are parallel on the ground, so their images meet in one point;
    fence rails, stands and shadows mostly do not. The point is the pairwise intersection whose
    nearby lines (by angle, so a far point is judged fairly) carry the most length; with fewer than
    three lines nothing is filtered."""
    idx = np.nonzero(family)[0]
    if len(idx) < 3:
        return family
    L = lines[idx]
    best_mask, best_support = np.ones(len(idx), bool), -1.0
    for a, b in itertools.combinations(range(len(idx)), 2):
        vp = np.cross(L[a], L[b])
        if abs(vp[2]) > 1e-12:
            point = vp[:2] / vp[2]
            # angular tolerance: tol_px seen from 1000 px away, at least
            dist = np.abs(L[:, :2] @ point + L[:, 2])
            reach = np.maximum(np.linalg.norm(point), 1000.0) / 1000.0
            near = dist < tol_px * reach
        else:  # parallel in the image: vanishing point at infinity
            direction = np.array([-L[a, 1], L[a, 0]])
            near = np.abs(L[:, :2] @ direction) < 0.01
        total = support[idx][near].sum()
        if total > best_support:
            best_mask, best_support = near, total
    out = np.zeros_like(family)
    out[idx[best_mask]] = True
    return out


def _line_through(p: tuple[float, float], q: tuple[float, float]) -> np.ndarray:
    line = np.cross((*p, 1.0), (*q, 1.0))
    return line / np.hypot(line[0], line[1])


def _refit_line(pixels: np.ndarray, line: np.ndarray, seg_points: np.ndarray, band: float) -> np.ndarray:
    """Total-least-squares refit of a line to the mask pixels within `band` of it, along its segments' span."""
    direction = np.array([-line[1], line[0]])
    span = seg_points @ direction
    d = pixels @ line[:2] + line[2]
    s = pixels @ direction
    near = (np.abs(d) < band) & (s >= span.min()) & (s <= span.max())
    if near.sum() < 10:
        return line
    pts = pixels[near]
    mean = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - mean, full_matrices=False)
    normal = vt[1]
    out = np.array([normal[0], normal[1], -normal @ mean])
    return out if out[:2] @ line[:2] > 0 else -out


# Court lines the search pairs with image lines: horizontal ones far to near, the others left to right.
_H_MODEL = np.array([[0.0, 1.0, -y] for y in (g.BASELINE_Y - g.BASELINE_WIDTH / 2, g.SERVICE_LINE_Y - g.LINE_WIDTH / 2,
                                              -(g.SERVICE_LINE_Y - g.LINE_WIDTH / 2), -(g.BASELINE_Y - g.BASELINE_WIDTH / 2))])
_V_MODEL = np.array([[1.0, 0.0, -x] for x in (-(g.DOUBLES_HALF_WIDTH - g.LINE_WIDTH / 2), -(g.SINGLES_HALF_WIDTH - g.LINE_WIDTH / 2),
                                              0.0, g.SINGLES_HALF_WIDTH - g.LINE_WIDTH / 2, g.DOUBLES_HALF_WIDTH - g.LINE_WIDTH / 2)])


def _court_samples(spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) along the fitted court lines, homogeneous ground coords (x, y, 1), and their line index."""
    pts, idx = [], []
    for i, line in enumerate(FIT_LINES):
        a, b = np.array(line.start), np.array(line.end)
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing_m)) + 1)
        s = np.linspace(0.0, 1.0, n)[:, None]
        xy = a + s * (b - a)
        pts.append(np.hstack([xy, np.ones((n, 1))]))
        idx.append(np.full(n, i))
    return np.vstack(pts), np.concatenate(idx)


COARSE_SAMPLES, COARSE_SAMPLE_LINE = _court_samples(0.75)
FINE_SAMPLES, FINE_SAMPLE_LINE = _court_samples(0.1)


def _sample_weights(uv: np.ndarray, line_of_sample: np.ndarray, cap_px: float) -> np.ndarray:
    """Pixel length (..., M) each projected sample stands for: the distance to the next sample on the
    same court line, capped. Weighting by it makes scores count image pixels, as Farin's do, so a
    court shrunk onto some small pattern cannot outscore the real, large one."""
    step = np.linalg.norm(np.diff(uv, axis=-2), axis=-1)
    same = line_of_sample[1:] == line_of_sample[:-1]
    step = np.where(same & np.isfinite(step), np.minimum(step, cap_px), 0.0)
    return np.concatenate([step, np.zeros(step.shape[:-1] + (1,))], axis=-1)


def _support_of_projections(uv: np.ndarray, line_of_sample: np.ndarray, support_mask: np.ndarray, cap_px: float):
    """Pixel-weighted (hit, visible-miss) sums (...,) and per-sample hit/visible flags for projected samples."""
    h, w = support_mask.shape
    u, v = uv[..., 0], uv[..., 1]
    inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    ui = np.where(inside, u, 0).astype(np.int32)
    vi = np.where(inside, v, 0).astype(np.int32)
    hit = support_mask[vi, ui] & inside
    weight = _sample_weights(uv, line_of_sample, cap_px)
    return (weight * hit).sum(-1), (weight * (inside & ~hit)).sum(-1), hit, inside, weight


def score_homographies(H: np.ndarray, support_mask: np.ndarray, fine: bool = False, chunk: int = 2048) -> np.ndarray:
    """Batched score of homographies (N, 3, 3) ground -> image: pixels of projected court lines on
    white minus half of those visible but off white (Farin's measure). Outside the image counts nothing."""
    samples, line_of_sample = (FINE_SAMPLES, FINE_SAMPLE_LINE) if fine else (COARSE_SAMPLES, COARSE_SAMPLE_LINE)
    scores = np.empty(len(H))
    cap = 0.05 * max(support_mask.shape)
    for start in range(0, len(H), chunk):
        x = H[start:start + chunk].astype(np.float32) @ samples.T.astype(np.float32)  # (n, 3, M)
        z = x[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.where((z > 0)[..., None], np.stack([x[:, 0] / z, x[:, 1] / z], axis=-1), np.nan)
        hit, miss, *_ = _support_of_projections(uv, line_of_sample, support_mask, cap)
        scores[start:start + chunk] = hit - 0.5 * miss
    return scores


def _homographies_from_lines(img_h: np.ndarray, img_v: np.ndarray, image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """All ordered-pair hypotheses: homographies (N, 3, 3) court ground -> image from four line
    intersections, and a validity flag (intersections finite, court far side up and +x to the right, not tiny)."""
    hi = list(itertools.combinations(range(len(img_h)), 2))
    vi = list(itertools.combinations(range(len(img_v)), 2))
    hm = list(itertools.combinations(range(len(_H_MODEL)), 2))
    vm = list(itertools.combinations(range(len(_V_MODEL)), 2))
    if not hi or not vi:
        return np.zeros((0, 3, 3)), np.zeros(0, bool)
    combos = np.array([(a, b, c, d, e, f2, g2, h2) for (a, b) in hi for (c, d) in vi for (e, f2) in hm for (g2, h2) in vm])
    # Image corners: intersections of (h0, h1) x (v0, v1) in the order (h0v0, h0v1, h1v0, h1v1).
    H0, H1 = img_h[combos[:, 0]], img_h[combos[:, 1]]
    V0, V1 = img_v[combos[:, 2]], img_v[combos[:, 3]]
    img_pts = np.stack([np.cross(H0, V0), np.cross(H0, V1), np.cross(H1, V0), np.cross(H1, V1)], axis=1)
    MH0, MH1 = _H_MODEL[combos[:, 4]], _H_MODEL[combos[:, 5]]
    MV0, MV1 = _V_MODEL[combos[:, 6]], _V_MODEL[combos[:, 7]]
    mod_pts = np.stack([np.cross(MH0, MV0), np.cross(MH0, MV1), np.cross(MH1, MV0), np.cross(MH1, MV1)], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        img_xy = img_pts[..., :2] / img_pts[..., 2:3]
        mod_xy = mod_pts[..., :2] / mod_pts[..., 2:3]
    ok = np.isfinite(img_xy).all(axis=(1, 2)) & (np.abs(img_xy) < 1e5).all(axis=(1, 2))
    img_xy = np.where(ok[:, None, None], img_xy, 0.0)
    H = _batch_homography(mod_xy, img_xy)
    ok &= np.isfinite(H).all(axis=(1, 2))
    # Orientation: at the court centre, +x goes right in the image and +y (far) goes up, and the
    # horizon does not cut the court's centre cross (same sign of w).
    c = np.einsum("nij,j->ni", H, [0.0, 0.0, 1.0])
    cx = np.einsum("nij,j->ni", H, [1.0, 0.0, 1.0])
    cy = np.einsum("nij,j->ni", H, [0.0, 1.0, 1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        p0 = c[:, :2] / c[:, 2:3]
        dx = cx[:, :2] / cx[:, 2:3] - p0
        dy = cy[:, :2] / cy[:, 2:3] - p0
    ok &= (dx[:, 0] > 0) & (dy[:, 1] < 0) & (c[:, 2] * cx[:, 2] > 0) & (c[:, 2] * cy[:, 2] > 0)
    ok &= np.isfinite(p0).all(axis=1)
    # Size: the doubles court covers at least 2% of the frame and its corners lie within a few
    # frame sizes of it (a broadcast court fills much of the picture).
    H = np.where(ok[:, None, None], H, np.eye(3))
    quad = _project_ground(H, _OUTER_CORNERS[[0, 2, 3, 1]])  # a closed loop: near-left, near-right, far-right, far-left
    x, y = quad[..., 0], quad[..., 1]
    area = 0.5 * np.abs((x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1))
    extent = max(image_size)
    ok &= (area >= 0.02 * image_size[0] * image_size[1]) & (np.abs(quad) < 3.0 * extent).all(axis=(1, 2))
    return H, ok


_OUTER_CORNERS = np.array([[sx * g.DOUBLES_HALF_WIDTH, sy * g.BASELINE_Y] for sx in (-1, 1) for sy in (-1, 1)])


def _project_ground(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Pixels (N, M, 2) of ground points xy (M, 2) under homographies (N, 3, 3)."""
    x = np.einsum("nij,mj->nmi", H, np.hstack([xy, np.ones((len(xy), 1))]))
    with np.errstate(divide="ignore", invalid="ignore"):
        return x[..., :2] / x[..., 2:3]


def _batch_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Exact 4-point homographies (N, 3, 3) with h33 = 1 from src (N, 4, 2) to dst (N, 4, 2)."""
    n = len(src)
    A = np.zeros((n, 8, 8))
    rhs = np.zeros((n, 8))
    x, y = src[..., 0], src[..., 1]
    u, v = dst[..., 0], dst[..., 1]
    A[:, 0::2, 0], A[:, 0::2, 1], A[:, 0::2, 2] = x, y, 1.0
    A[:, 0::2, 6], A[:, 0::2, 7] = -u * x, -u * y
    A[:, 1::2, 3], A[:, 1::2, 4], A[:, 1::2, 5] = x, y, 1.0
    A[:, 1::2, 6], A[:, 1::2, 7] = -v * x, -v * y
    rhs[:, 0::2], rhs[:, 1::2] = u, v
    good = np.abs(np.linalg.det(A)) > 1e-12
    sol = np.full((n, 8), np.nan)
    if good.any():
        sol[good] = np.linalg.solve(A[good], rhs[good][..., None])[..., 0]
    return np.concatenate([sol, np.ones((n, 1))], axis=1).reshape(n, 3, 3)


def evaluate_fit(camera: PinholeCamera, lines: FrameLines, rms_px: float) -> CourtFit:
    """Line support of a camera: pixel-weighted fraction of the visible projected court lines on white,
    overall and per line, and the Farin score."""
    uv = camera.project(np.hstack([FINE_SAMPLES[:, :2], np.zeros((len(FINE_SAMPLES), 1))]))
    hit_w, miss_w, hit, inside, weight = _support_of_projections(uv, FINE_SAMPLE_LINE, lines.support_mask,
                                                                  0.05 * max(lines.support_mask.shape))
    per_line_visible = np.bincount(FINE_SAMPLE_LINE, inside * weight, minlength=len(FIT_LINES))
    per_line_hit = np.bincount(FINE_SAMPLE_LINE, hit * weight, minlength=len(FIT_LINES))
    long_enough = per_line_visible >= 20.0 * lines.scale
    per_line = np.where(long_enough, per_line_hit / np.maximum(per_line_visible, 1e-9), 0.0)
    support = float(hit_w / max(hit_w + miss_w, 1e-9))
    return CourtFit(camera, support, int((per_line >= 0.5).sum()), float(rms_px), float(hit_w - 0.5 * miss_w))


def plausible_camera(camera: PinholeCamera | None, image_size: tuple[int, int]) -> bool:
    """A broadcast-like camera: a focal length between a very wide and a long zoom, above the ground,
    on the near side (the court's 180-degree symmetry is resolved that way), looking down at the court."""
    if camera is None:
        return False
    size = max(image_size)
    x, y, z = camera.centre
    looks_down = camera.rotation[2, 2] < 0  # the optical axis has a downward component
    return bool(0.3 * size < camera.focal < 12.0 * size and 0.5 < z < 200.0 and y < 0.0 and abs(x) < 100.0 and looks_down)


def fit_is_good(fit: CourtFit | None, config: CourtDetectionConfig) -> bool:
    return fit is not None and fit.support >= config.min_support and fit.lines_supported >= config.min_lines_supported


def detect_court(image: np.ndarray, config: CourtDetectionConfig | None = None,
                 lines: FrameLines | None = None) -> CourtFit | None:
    """Full search for the court in one RGB frame: the best refined fit, or None when no line
    hypothesis gives a plausible camera. Whether the fit is good enough is `fit_is_good`'s call."""
    config = config or CourtDetectionConfig()
    lines = lines if lines is not None else frame_lines(image, config)
    img_h, img_v = detect_image_lines(lines, config)
    if len(img_h) < 2 or len(img_v) < 2:
        return None
    H, ok = _homographies_from_lines(img_h, img_v, lines.mask.shape[::-1])
    if not ok.any():
        return None
    H = H[ok]
    coarse = score_homographies(H, lines.search_mask)
    top = np.argsort(-coarse)[: 300]
    fine = score_homographies(H[top], lines.search_mask, fine=True)
    H = H[top[np.argsort(-fine)]]
    h, w = lines.mask.shape
    s = lines.scale
    quick = lines.pixels[:: max(1, len(lines.pixels) // 3000)]
    corners = _project_ground(H, _OUTER_CORNERS)
    chosen: list[np.ndarray] = []
    candidates: list[CourtFit] = []
    for i in range(len(H)):
        if len(candidates) >= config.candidates_refined:
            break
        if any(np.nanmax(np.linalg.norm(corners[i] - c, axis=-1)) < 20.0 * s for c in chosen):
            continue  # a near-duplicate of a hypothesis already refined
        chosen.append(corners[i])
        camera = camera_from_homography(H[i] / H[i, 2, 2], (w, h))
        if not plausible_camera(camera, (w, h)):
            continue
        camera, line_fit = refine_camera(camera, quick, bands_px=(10 * s, 5 * s), loss_scale_px=max(1.0, s), iterations=3)
        if plausible_camera(camera, (w, h)):
            candidates.append(evaluate_fit(camera, lines, line_fit.rms_px))
    if not candidates:
        return None
    best = max(candidates, key=lambda fit: fit.score)
    camera, line_fit = refine_camera(best.camera, lines.pixels, bands_px=(6 * s, 3 * s, 2 * s), loss_scale_px=max(1.0, s),
                                     fit_distortion=config.fit_distortion)
    return evaluate_fit(camera, lines, line_fit.rms_px)
