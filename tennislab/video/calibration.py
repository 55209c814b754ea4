"""A full pinhole camera for a broadcast frame, from a court homography and the court's line pixels.

The camera has square pixels, the principal point at the image centre and no distortion, so it has
seven parameters: the focal length, the rotation and the camera centre (in court metres). A court
homography gives a first guess (focal length from the two orthonormality constraints on its
columns, then the decomposition H ~ K [r1 r2 t]); the refinement then fits all seven parameters to
the white-line pixels, each pixel pulled onto the projection of the nearest court line (iterative
closest line), with a robust loss so that players, logos and the net tape do not drag it.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from tennislab.court.geometry import court_lines

# Court lines long enough to fit (the 10 cm centre marks carry no usable direction).
FIT_LINES = [line for line in court_lines() if np.hypot(*np.subtract(line.end, line.start)) > 1.0]
FIT_SEGMENTS = np.array([[(*line.start, 0.0), (*line.end, 0.0)] for line in FIT_LINES])  # (L, 2, 3)


@dataclasses.dataclass(frozen=True)
class PinholeCamera:
    """x_pixel ~ K (R X + t) for court points X; K = [[f, 0, cx], [0, f, cy], [0, 0, 1]].

    `centre` is the camera position in court metres; R maps court axes to camera axes (x right,
    y down, z along the optical axis), so t = -R centre.
    """

    focal: float
    principal_point: tuple[float, float]
    rotation: np.ndarray
    centre: np.ndarray
    distortion: float = 0.0
    """radial division-model coefficient k: undistorted = c + (p - c) / (1 + k r^2), r the distance
    from the principal point over the half-diagonal (P is the undistorted pinhole; 0 means exact)"""

    @property
    def K(self) -> np.ndarray:
        cx, cy = self.principal_point
        return np.array([[self.focal, 0.0, cx], [0.0, self.focal, cy], [0.0, 0.0, 1.0]])

    @property
    def translation(self) -> np.ndarray:
        return -self.rotation @ self.centre

    @property
    def P(self) -> np.ndarray:
        """The 3x4 projection matrix from court metres to pixels, scaled so that P[2, :3] is a unit vector."""
        return self.K @ np.hstack([self.rotation, self.translation[:, None]])

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of court points (N, 3); points behind the camera come out as NaN."""
        cam = (np.asarray(points, dtype=float) - self.centre) @ self.rotation.T
        depth = cam[:, 2:3]
        uv = cam[:, :2] / np.where(depth > 1e-6, depth, np.nan)
        return distort(uv * self.focal + np.asarray(self.principal_point), self.principal_point, self.distortion)

    def params(self) -> np.ndarray:
        """[log f, rotation vector (3), centre (3)]: the seven numbers the refinement moves."""
        rvec = cv2.Rodrigues(self.rotation)[0].ravel()
        return np.concatenate([[np.log(self.focal)], rvec, self.centre])

    @classmethod
    def from_params(cls, params: np.ndarray, principal_point: tuple[float, float], distortion: float = 0.0) -> "PinholeCamera":
        rotation = cv2.Rodrigues(np.asarray(params[1:4], dtype=float))[0]
        return cls(float(np.exp(params[0])), principal_point, rotation, np.asarray(params[4:7], dtype=float), float(distortion))


def undistort(points: np.ndarray, principal_point: tuple[float, float], k: float) -> np.ndarray:
    """Division model: pixels (N, 2) as an ideal pinhole would have seen them."""
    if k == 0.0:
        return points
    c = np.asarray(principal_point)
    d = points - c
    r2 = (d**2).sum(-1, keepdims=True) / (c @ c)
    return c + d / (1.0 + k * r2)


def distort(points: np.ndarray, principal_point: tuple[float, float], k: float) -> np.ndarray:
    """Inverse of `undistort` (closed form of the division model's quadratic in the distorted radius)."""
    if k == 0.0:
        return points
    c = np.asarray(principal_point)
    d = points - c
    ru = np.sqrt((d**2).sum(-1, keepdims=True) / (c @ c))
    disc = 1.0 - 4.0 * k * ru**2
    with np.errstate(invalid="ignore", divide="ignore"):
        rd = np.where(ru > 1e-12, (1.0 - np.sqrt(disc)) / (2.0 * k * ru), 0.0)
        scale = np.where(ru > 1e-12, rd / ru, 1.0)
    return c + d * np.where(disc >= 0, scale, np.nan)


def ground_homography(camera: PinholeCamera) -> np.ndarray:
    """The 3x3 homography from court ground coordinates (x, y, 1) to pixels."""
    P = camera.P
    return P[:, [0, 1, 3]]


def focal_from_homography(H: np.ndarray, principal_point: tuple[float, float]) -> float | None:
    """Focal length (px) that makes H's first two columns orthogonal and of equal length, or None.

    With K = diag(f, f, 1) after moving the principal point to the origin, the constraints
    h1' W h2 = 0 and h1' W h1 = h2' W h2 (W = K^-T K^-1) are linear in w = 1 / f^2; they are solved
    together in least squares. None when the view is degenerate (w <= 0), e.g. a fronto-parallel plane.
    """
    cx, cy = principal_point
    G = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]]) @ H
    G = G / np.linalg.norm(G[:, :2])
    h1, h2 = G[:, 0], G[:, 1]
    a = np.array([h1[0] * h2[0] + h1[1] * h2[1], h1[0] ** 2 + h1[1] ** 2 - h2[0] ** 2 - h2[1] ** 2])
    b = np.array([h1[2] * h2[2], h1[2] ** 2 - h2[2] ** 2])
    denom = a @ a
    if denom < 1e-18:
        return None
    w = -(a @ b) / denom
    return float(1.0 / np.sqrt(w)) if w > 0 else None


def camera_from_homography(H: np.ndarray, image_size: tuple[int, int], focal: float | None = None) -> PinholeCamera | None:
    """Decompose a court-to-image homography into a pinhole camera above the court, or None.

    The focal length is estimated from H unless given; where H does not determine it (or gives an
    implausible value) the authors' fallback f = max(W, H) is used. None when H is singular or puts
    the camera below the ground (a mirrored fit).
    """
    width, height = image_size
    pp = (width / 2.0, height / 2.0)
    if focal is None:
        focal = focal_from_homography(H, pp)
        if focal is None or not (0.2 * max(width, height) < focal < 20.0 * max(width, height)):
            focal = float(max(width, height))
    K = np.array([[focal, 0.0, pp[0]], [0.0, focal, pp[1]], [0.0, 0.0, 1.0]])
    M = np.linalg.solve(K, H)
    scale = 2.0 / (np.linalg.norm(M[:, 0]) + np.linalg.norm(M[:, 1]))
    if not np.isfinite(scale):
        return None
    if M[2, 2] * scale < 0:  # the court centre must lie in front of the camera
        scale = -scale
    r1, r2, t = M[:, 0] * scale, M[:, 1] * scale, M[:, 2] * scale
    u, _, vt = np.linalg.svd(np.stack([r1, r2, np.cross(r1, r2)], axis=1))
    rotation = u @ vt
    if np.linalg.det(rotation) < 0:
        return None
    centre = -rotation.T @ t
    if centre[2] <= 0:
        return None
    return PinholeCamera(float(focal), pp, rotation, centre)


def projected_segments(camera_params: np.ndarray, principal_point: tuple[float, float]) -> np.ndarray:
    """Image endpoints (L, 2, 2) of the fitted court lines for camera parameters (NaN when behind)."""
    cam = PinholeCamera.from_params(camera_params, principal_point)
    return cam.project(FIT_SEGMENTS.reshape(-1, 3)).reshape(-1, 2, 2)


def nearest_line(points: np.ndarray, segments: np.ndarray, max_distance: float) -> tuple[np.ndarray, np.ndarray]:
    """For each pixel (N, 2), the index of the nearest segment (L, 2, 2) within max_distance (-1 if
    none) and that distance."""
    a, b = segments[:, 0], segments[:, 1]
    ab = b - a
    length2 = np.maximum((ab**2).sum(-1), 1e-9)
    rel = points[:, None, :] - a[None]
    s = np.clip((rel * ab[None]).sum(-1) / length2[None], 0.0, 1.0)
    dist = np.linalg.norm(rel - s[..., None] * ab[None], axis=-1)
    dist = np.where(np.isfinite(dist), dist, np.inf)
    index = dist.argmin(axis=1)
    best = dist[np.arange(len(points)), index]
    return np.where(best <= max_distance, index, -1), best


def _line_residuals(params: np.ndarray, pp, points: np.ndarray, line_index: np.ndarray) -> np.ndarray:
    """Signed pixel distance of each point to the projected court line it was associated with."""
    seg = projected_segments(params, pp)  # (L, 2, 2)
    d = seg[:, 1] - seg[:, 0]
    normal = np.stack([-d[:, 1], d[:, 0]], axis=-1) / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
    offset = -(normal * seg[:, 0]).sum(-1)
    res = points[:, 0] * normal[line_index, 0] + points[:, 1] * normal[line_index, 1] + offset[line_index]
    return np.where(np.isfinite(res), res, 1e3)


@dataclasses.dataclass(frozen=True)
class LineFit:
    """The associated pixels of a refinement, kept so the camera can be re-solved under constraints."""

    points: np.ndarray      # (N, 2) pixels
    line_index: np.ndarray  # (N,) index into FIT_LINES
    rms_px: float           # robust RMS of the final residuals (inliers within 3 robust scales)
    inlier_fraction: float = 0.0  # share of the associated pixels that are inliers


def refine_camera(
    camera: PinholeCamera,
    line_pixels: np.ndarray,
    bands_px: tuple[float, ...] = (12.0, 6.0, 3.0),
    loss_scale_px: float = 1.0,
    fixed_centre: np.ndarray | None = None,
    fit_distortion: bool = False,
    iterations: int = 8,
) -> tuple[PinholeCamera, LineFit]:
    """Iterative closest line: associate white pixels to the nearest projected court line within a
    shrinking band (twice per band), then solve the camera parameters by robust least squares on
    the point-to-line distances. With `fixed_centre`, only the focal length and rotation move (a
    broadcast camera pans and zooms about a fixed head); with `fit_distortion`, the radial
    distortion moves too (wide lenses; a broadcast zoom lens has next to none)."""
    pp = camera.principal_point
    full = np.concatenate([camera.params(), [camera.distortion]])
    if fixed_centre is not None:
        full[4:7] = fixed_centre
    free_mask = np.ones(8, bool)
    free_mask[4:7] = fixed_centre is None
    free_mask[7] = fit_distortion
    steps = np.concatenate([_FD_STEPS, [1e-4]])[free_mask]
    fit = LineFit(np.zeros((0, 2)), np.zeros(0, dtype=int), np.inf)
    for band in np.repeat(bands_px, 2):  # re-associate once more after each band's first solve
        ideal = undistort(line_pixels, pp, full[7])
        index, _ = nearest_line(ideal, projected_segments(full[:7], pp), band)
        keep = index >= 0
        if keep.sum() < 20 or len(np.unique(index[keep])) < 4:
            break
        pts, idx = line_pixels[keep], index[keep]

        def residuals(free: np.ndarray, base: np.ndarray = full) -> np.ndarray:
            x = base.copy()
            x[free_mask] = free
            return _line_residuals(x[:7], pp, undistort(pts, pp, x[7]), idx)

        # A wide band starts far from the lines: its loss is as wide, so distant pixels still pull.
        scale = max(loss_scale_px, band / 4.0)
        free = _robust_gauss_newton(residuals, full[free_mask], steps, scale, iterations)
        full = full.copy()
        full[free_mask] = free
        res = np.abs(residuals(free))
        inlier = res < 3.0 * max(loss_scale_px, 1.0)
        rms = float(np.sqrt(np.mean(res[inlier] ** 2))) if inlier.any() else np.inf
        fit = LineFit(pts, idx, rms, float(inlier.mean()))
    return PinholeCamera.from_params(full[:7], pp, full[7]), fit


# Finite-difference steps for [log f, rotation vector, centre (m)]: each moves a pixel by ~0.1.
_FD_STEPS = np.array([1e-4, 1e-5, 1e-5, 1e-5, 1e-3, 1e-3, 1e-3])


def _robust_gauss_newton(residuals, x: np.ndarray, steps: np.ndarray, scale: float, iterations: int) -> np.ndarray:
    """Levenberg-damped, iteratively reweighted Gauss-Newton with a soft-L1 (pseudo-Huber) loss.

    Few parameters and many residuals: the Jacobian comes from forward differences and the step from
    the small normal equations, far cheaper than a general solver's SVD of the whole Jacobian."""

    def cost(r: np.ndarray) -> float:
        return float(np.sum(np.sqrt(1.0 + (r / scale) ** 2) - 1.0))

    r = residuals(x)
    current = cost(r)
    damping = 1e-3
    for _ in range(iterations):
        J = np.stack([(residuals(x + e) - r) / h for e, h in zip(np.diag(steps), steps)], axis=1)
        w = 1.0 / np.sqrt(1.0 + (r / scale) ** 2)
        A = J.T @ (w[:, None] * J)
        g = J.T @ (w * r)
        improved = False
        for _ in range(6):
            step = -np.linalg.solve(A + damping * np.diag(np.diag(A) + 1e-12), g)
            r_new = residuals(x + step)
            new = cost(r_new)
            if np.isfinite(new) and new < current:
                x, r, current, improved = x + step, r_new, new, True
                damping = max(damping / 3.0, 1e-7)
                break
            damping *= 10.0
        if not improved or np.all(np.abs(step) < 0.05 * steps):
            break
    return x


def look_at_camera(centre: np.ndarray, target: np.ndarray, focal: float, image_size: tuple[int, int], roll_deg: float = 0.0) -> PinholeCamera:
    """A camera at `centre` (court metres) whose optical axis passes through `target`, court z up
    in the image (camera y down), rolled by roll_deg about the axis."""
    centre, target = np.asarray(centre, dtype=float), np.asarray(target, dtype=float)
    forward = (target - centre) / np.linalg.norm(target - centre)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R
    return PinholeCamera(float(focal), (image_size[0] / 2.0, image_size[1] / 2.0), R, centre)
