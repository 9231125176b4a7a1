"""Positions from camera images (OpenCV), and a synthetic camera for the stand-in.

Geometry. The platform's plane (metres, the workspace's x, y) maps to the image (pixels,
``u`` to the right, ``v`` down) by a homography ``H``: ``[u, v, 1] ~ H [x, y, 1]``. The
camera looks down at the platform with the image's ``u`` roughly along ``x`` and its top at
the workspace's upper ``y`` (within about 30 degrees). Four dark **marks** are drawn on the
platform, one beyond each corner of the workspace; their positions in metres come in HELLO.

:class:`Camera` (the controller's side), per image:

1. on the first image only (:meth:`Camera.calibrate`): the marks are the four dark blobs
   furthest out towards the image's corners; their sub-pixel centres and their known
   positions give ``H`` (``cv2.getPerspectiveTransform``); the platform's brightness without
   the objects (a normalized box blur of the image with the dark blobs cut out) gives the
   threshold map (halfway between the platform and the objects) and the noise floor;
2. dark blobs below the threshold map (``cv2.compare``, ``cv2.findContours``), kept when
   their area is that of one object (a blob of two touching objects is not used);
3. sub-pixel centres: the centroid of the blob's darkness ``1 - I / B`` (``B`` the platform's
   brightness) above the noise floor, over the blob grown by the blur;
4. pixels to metres by ``H^-1``; detections to objects by the Hungarian assignment
   (``scipy.optimize.linear_sum_assignment``) on the distance to the predicted positions,
   gated: an object with no detection within :attr:`CameraSettings.gate` is not valid.

:class:`SyntheticCamera` (the stand-in's side) renders 8-bit grey frames of the platform: the
objects as dark discs to scale (anti-aliased), the marks, a slightly tilted view (a
homography with keystone), uneven light (a gradient and vignetting), Gaussian blur and
seeded sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

#: Corners of the workspace in mark order: (lower x, lower y), (upper, lower), (upper, upper),
#: (lower, upper).
CORNERS = ((0, 0), (1, 0), (1, 1), (0, 1))


class CameraError(ValueError):
    """An image the camera cannot use (its marks are not found, it has the wrong size)."""


def mark_positions(workspace: np.ndarray, offset: float = 0.01) -> np.ndarray:
    """``(4, 2)`` mark positions, m: ``offset`` beyond each workspace corner along x and y,
    in :data:`CORNERS` order."""
    ws = np.asarray(workspace, dtype=float)[:, :2]
    out = np.empty((4, 2))
    for i, (cx, cy) in enumerate(CORNERS):
        out[i] = [ws[cx, 0] + (2 * cx - 1) * offset, ws[cy, 1] + (2 * cy - 1) * offset]
    return out


def apply_homography(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(n, 2)`` points mapped by the ``(3, 3)`` homography ``h``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
    if p.shape[0] == 0:
        return np.zeros((0, 2))
    return cv2.perspectiveTransform(p, np.asarray(h, dtype=np.float64)).reshape(-1, 2)


# ---------------------------------------------------------------------- synthetic camera


@dataclass(frozen=True)
class SyntheticSettings:
    """The synthetic camera's optics, light and sensor.

    Attributes
    ----------
    size
        ``(width, height)``, pixels.
    margin
        Pixels between the marks' extent and the image border (the narrower side).
    keystone
        Relative perspective distortion of the view (0: straight down).
    rotation
        Rotation of the view, rad.
    blur
        Standard deviation of the optics' Gaussian blur, pixels.
    noise
        Standard deviation of the sensor noise, grey levels.
    light
        Unevenness of the light: a linear gradient of ``+- light`` and a vignetting of
        ``light`` at the corners, relative.
    exposure
        Grey level of a white surface in the middle of the image.
    platform, objects, marks
        Reflectances (0 black, 1 white) of the platform, the objects and the marks.
    mark_radius, mark_offset
        Radius of the round marks and their distance beyond the workspace corners, m.
    """

    size: tuple[int, int] = (640, 480)
    margin: float = 16.0
    keystone: float = 0.03
    rotation: float = 0.02
    blur: float = 1.0
    noise: float = 2.0
    light: float = 0.2
    exposure: float = 240.0
    platform: float = 0.8
    objects: float = 0.15
    marks: float = 0.05
    mark_radius: float = 0.003
    mark_offset: float = 0.01

    def __post_init__(self) -> None:
        w, h = self.size
        if not (16 <= w <= 65535 and 16 <= h <= 65535):
            raise ValueError(f"camera size {self.size} must be 16..65535 pixels each way")
        for name in ("blur", "noise", "light", "keystone", "mark_radius", "mark_offset"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"camera {name} must be a number >= 0")
        if not 0 <= self.objects < self.platform <= 1 or not 0 <= self.marks < self.platform:
            raise ValueError("the objects and marks must be darker than the platform")


class SyntheticCamera:
    """Renders grey frames of the platform with the objects as discs.

    Parameters
    ----------
    workspace
        ``(2, 2)`` lower and upper corner, m.
    radii
        ``(M,)`` object radii, m.
    settings
        Optics, light and sensor.
    seed
        Seed of the sensor noise.
    """

    def __init__(
        self,
        workspace: np.ndarray,
        radii: np.ndarray,
        settings: SyntheticSettings | None = None,
        seed: int = 0,
    ) -> None:
        s = settings or SyntheticSettings()
        self.settings = s
        self.radii = np.asarray(radii, dtype=float)
        self.workspace = np.asarray(workspace, dtype=float)[:, :2]
        self.marks = mark_positions(self.workspace, s.mark_offset)
        w, h = s.size
        self.size = (w, h)
        self.homography = self._view(s)
        self.pixel = self._pixel_size()
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        inv = np.linalg.inv(self.homography)
        den = inv[2, 0] * xx + inv[2, 1] * yy + inv[2, 2]
        # metric coordinates of every pixel centre (float64 for the disc edges)
        self._x = (inv[0, 0] * xx + inv[0, 1] * yy + inv[0, 2]) / den
        self._y = (inv[1, 0] * xx + inv[1, 1] * yy + inv[1, 2]) / den
        cx, cy = (w - 1) / 2, (h - 1) / 2
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / (cx**2 + cy**2)
        self.gain = (
            1.0 + s.light * (xx - cx) / cx * 0.7 - s.light * (yy - cy) / cy * 0.3 - s.light * r2
        ).astype(np.float32)
        scene = np.full((h, w), s.platform, dtype=np.float32)
        for m in self.marks:
            self._disc(scene, m, s.mark_radius, s.marks)
        self._base = self._blur(scene * self.gain * np.float32(s.exposure))
        rng = np.random.default_rng([int(seed), 4111])
        pad = 64
        #: a seeded bank of noise fields; each frame takes one at a random offset
        self._noise = (rng.standard_normal((4, h + pad, w + pad)) * s.noise).astype(np.float32)
        self._rng = np.random.default_rng([int(seed), 4112])
        self._pad = pad

    def _view(self, s: SyntheticSettings) -> np.ndarray:
        """The homography metres -> pixels: the marks' extent fills the image less a margin,
        rotated, with keystone (the far side, upper y, a little narrower)."""
        w, h = s.size
        lo = self.marks.min(axis=0) - s.mark_radius
        hi = self.marks.max(axis=0) + s.mark_radius
        span = hi - lo
        scale = min((w - 2 * s.margin) / span[0], (h - 2 * s.margin) / span[1])
        scale /= 1 + s.keystone + abs(s.rotation)
        mid = (lo + hi) / 2
        src = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
        c, sn = math.cos(s.rotation), math.sin(s.rotation)
        dst = []
        for x, y in src:
            dx, dy = (x - mid[0]) * scale, (y - mid[1]) * scale
            if y > mid[1]:  # the far edge is narrower
                dx *= 1 - s.keystone
            u, v = c * dx - sn * dy, -(sn * dx + c * dy)  # image rows grow with -y
            dst.append([(w - 1) / 2 + u, (h - 1) / 2 + v])
        return np.asarray(
            cv2.getPerspectiveTransform(src.astype(np.float32), np.asarray(dst, np.float32)),
            dtype=float,
        )

    def _pixel_size(self) -> float:
        """Mean size of a pixel on the platform, m."""
        ws = self.workspace
        corners = np.array([[ws[0, 0], ws[0, 1]], [ws[1, 0], ws[0, 1]], [ws[1, 0], ws[1, 1]]])
        px = apply_homography(self.homography, corners)
        return float(
            0.5 * (np.linalg.norm(corners[1] - corners[0]) / np.linalg.norm(px[1] - px[0])
                   + np.linalg.norm(corners[2] - corners[1]) / np.linalg.norm(px[2] - px[1]))
        )

    def _blur(self, image: np.ndarray) -> np.ndarray:
        if self.settings.blur <= 0:
            return image
        return cv2.GaussianBlur(image, (0, 0), self.settings.blur)

    def _window(self, centre: np.ndarray, radius: float, pad: float) -> tuple[slice, slice]:
        w, h = self.size
        u, v = apply_homography(self.homography, centre[None, :])[0]
        r = radius / self.pixel * 1.2 + pad + 2
        u0, u1 = max(0, int(u - r)), min(w, int(u + r) + 2)
        v0, v1 = max(0, int(v - r)), min(h, int(v + r) + 2)
        return slice(v0, max(v0, v1)), slice(u0, max(u0, u1))

    def _disc(self, scene: np.ndarray, centre: np.ndarray, radius: float, level: float) -> None:
        """Paint a disc of reflectance ``level`` into ``scene`` (anti-aliased edge)."""
        rows, cols = self._window(centre, radius, 0)
        d = np.hypot(self._x[rows, cols] - centre[0], self._y[rows, cols] - centre[1])
        cover = np.clip(0.5 - (d - radius) / self.pixel, 0.0, 1.0).astype(np.float32)
        scene[rows, cols] += cover * (np.float32(level) - scene[rows, cols])

    def render(self, positions: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """The ``(height, width)`` uint8 frame with the objects at ``positions (M, 2)``, m
        (an object whose ``valid`` flag is False is not drawn: it is hidden)."""
        s = self.settings
        p = np.asarray(positions, dtype=float)[:, :2]
        show = np.ones(len(p), dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
        out = self._base.copy()
        pad = int(math.ceil(4 * s.blur))
        for i in np.flatnonzero(show & np.all(np.isfinite(p), axis=1)):
            rows, cols = self._window(p[i], self.radii[i], pad)
            if rows.stop <= rows.start or cols.stop <= cols.start:
                continue  # outside the image
            d = np.hypot(self._x[rows, cols] - p[i, 0], self._y[rows, cols] - p[i, 1])
            cover = np.clip(0.5 - (d - self.radii[i]) / self.pixel, 0.0, 1.0).astype(np.float32)
            # blur is linear: the blurred frame is the blurred platform plus the blurred
            # change each object makes (objects do not overlap)
            delta = cover * (np.float32(s.objects - s.platform) * np.float32(s.exposure))
            out[rows, cols] += self._blur(delta * self.gain[rows, cols])
        w, h = self.size
        i, du, dv = self._rng.integers(0, (4, self._pad, self._pad))
        out += self._noise[i, dv : dv + h, du : du + w]
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)

    def truth_pixels(self, positions: np.ndarray) -> np.ndarray:
        """``(M, 2)`` pixel positions of the given metric positions (the true map)."""
        return apply_homography(self.homography, np.asarray(positions, dtype=float)[:, :2])


# ---------------------------------------------------------------------- detection


@dataclass(frozen=True)
class CameraSettings:
    """Detection settings of :class:`Camera`.

    Attributes
    ----------
    gate
        An object is valid only with a detection within this distance of its predicted
        position, m.
    min_area, max_area
        A blob is an object when its area is within these fractions of the area an object
        of the smallest (largest) radius has in the image.
    grow
        Pixels the blob is grown by for its centroid (covers the blurred edge).
    """

    gate: float = 0.01
    min_area: float = 0.5
    max_area: float = 1.6
    grow: int = 3

    def __post_init__(self) -> None:
        if not self.gate > 0 or not 0 < self.min_area < 1 < self.max_area or self.grow < 0:
            raise ValueError("camera: gate > 0, 0 < min_area < 1 < max_area, grow >= 0")


@dataclass(frozen=True)
class Calibration:
    """What :meth:`Camera.calibrate` found in the first image.

    Attributes
    ----------
    homography
        ``(3, 3)`` metres -> pixels.
    marks_px
        ``(4, 2)`` the marks' sub-pixel centres.
    background
        ``(H, W)`` float32 brightness of the platform without objects.
    threshold
        ``(H, W)`` uint8: a pixel below it is an object's.
    floor
        Noise floor of the darkness ``1 - I / B``.
    pixel
        Mean pixel size on the platform, m.
    """

    homography: np.ndarray
    marks_px: np.ndarray
    background: np.ndarray
    threshold: np.ndarray
    floor: float
    pixel: float


def _round_blob(contour: np.ndarray, min_area: float = 12.0) -> bool:
    """A blob of at least ``min_area`` pixels that is roughly round (a mark or an object)."""
    area = cv2.contourArea(contour)
    if area < min_area:
        return False
    perimeter = cv2.arcLength(contour, True)
    return bool(4 * math.pi * area / max(perimeter, 1e-9) ** 2 > 0.6)


def _weighted_centre(
    image: np.ndarray, background: np.ndarray, blob: np.ndarray, rows: slice, cols: slice,
    floor: float,
) -> tuple[float, float] | None:
    """Sub-pixel centre (u, v) of the darkness in a window, over the pixels of ``blob``."""
    i = image[rows, cols].astype(np.float32)
    dark = 1.0 - i / np.maximum(background[rows, cols], 1.0) - np.float32(floor)
    dark = np.where(blob, np.maximum(dark, 0.0), 0.0).astype(np.float32)
    m = cv2.moments(dark)
    if m["m00"] <= 0:
        return None
    return cols.start + m["m10"] / m["m00"], rows.start + m["m01"] / m["m00"]


class Camera:
    """Object positions from the platform's camera images (see the module docstring).

    Parameters
    ----------
    size
        ``(width, height)`` of the images, pixels.
    marks
        ``(4, 2)`` mark positions, m, in :data:`CORNERS` order of the workspace's corners.
    radii
        ``(M,)`` object radii, m.
    settings
        Detection settings.
    """

    def __init__(
        self,
        size: tuple[int, int],
        marks: np.ndarray,
        radii: np.ndarray,
        settings: CameraSettings | None = None,
    ) -> None:
        self.size = (int(size[0]), int(size[1]))
        self.marks = np.asarray(marks, dtype=float).reshape(-1, 2)
        if self.marks.shape != (4, 2):
            raise CameraError(f"the camera needs 4 marks, the platform gives {len(self.marks)}")
        self.radii = np.asarray(radii, dtype=float)
        self.settings = settings or CameraSettings()
        self.calibration: Calibration | None = None
        self._last: np.ndarray | None = None

    # -------------------------------------------------------------- calibration

    def _check(self, image: np.ndarray) -> np.ndarray:
        img = np.asarray(image)
        w, h = self.size
        if img.dtype != np.uint8 or img.shape != (h, w):
            raise CameraError(
                f"an image of {img.shape[::-1]} {img.dtype} pixels, the camera's are "
                f"{w} x {h} uint8"
            )
        return img

    def calibrate(self, image: np.ndarray) -> Calibration:
        """The pixel map, the platform's brightness and the threshold from one image in which
        the four marks are seen (:class:`CameraError` when they are not)."""
        img = self._check(image)
        h, w = img.shape
        smooth = cv2.GaussianBlur(img, (0, 0), 1.0)
        # a first brightness of the platform: the image averaged over 8 x 8 pixel cells, a
        # median over 7 x 7 cells (wider than any object: the dark blobs go), back to full size
        small = cv2.resize(smooth, (max(8, w // 8), max(8, h // 8)), interpolation=cv2.INTER_AREA)
        first = cv2.resize(cv2.medianBlur(small, 7).astype(np.float32), (w, h),
                           interpolation=cv2.INTER_LINEAR)
        dark0 = 1.0 - smooth.astype(np.float32) / np.maximum(first, 1.0)
        sub = dark0[::4, ::4]  # the noise's spread from a sixteenth of the pixels
        spread = 1.4826 * float(np.median(np.abs(sub - np.median(sub))))
        mask = ((dark0 > max(0.15, 6 * spread)) * 255).astype(np.uint8)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        blobs = [c for c in contours if _round_blob(c)]
        if len(blobs) < 4 or len(blobs) > 4 * (len(self.radii) + 4):
            raise CameraError(
                f"{len(blobs)} dark blobs in the first image: the marks are not found"
            )
        # the platform's brightness: a normalized box blur with the dark blobs cut out
        cut = cv2.dilate(mask, np.ones((7, 7), np.uint8))
        keep = (cut == 0).astype(np.float32)
        k = (max(31, (min(h, w) // 8) | 1),) * 2
        num = cv2.blur(img.astype(np.float32) * keep, k)
        den = cv2.blur(keep, k)
        if float(den.min()) <= 1e-3:
            raise CameraError("the first image is mostly dark: no platform to see")
        background = num / den
        resid = (img.astype(np.float32) / np.maximum(background, 1.0) - 1.0)[::2, ::2][
            keep[::2, ::2] > 0
        ]
        sigma = 1.4826 * float(np.median(np.abs(resid - np.median(resid))))
        centres = np.array([np.mean(c.reshape(-1, 2), axis=0) for c in blobs])
        mid = centres.mean(axis=0)
        marks_px = np.empty((4, 2))
        used: set[int] = set()
        for j, (cx, cy) in enumerate(CORNERS):
            direction = np.array([2 * cx - 1, -(2 * cy - 1)], dtype=float)  # rows grow with -y
            score = (centres - mid) @ direction
            order = [int(i) for i in np.argsort(-score) if int(i) not in used]
            best = order[0]
            used.add(best)
            x, y, bw, bh = cv2.boundingRect(blobs[best])
            g = self.settings.grow
            rows = slice(max(0, y - g), min(h, y + bh + g))
            cols = slice(max(0, x - g), min(w, x + bw + g))
            blob = cv2.dilate(mask[rows, cols], np.ones((2 * g + 1, 2 * g + 1), np.uint8)) > 0
            c = _weighted_centre(img, background, blob, rows, cols, 3 * sigma)
            if c is None:
                raise CameraError("a mark without contrast in the first image")
            marks_px[j] = c
        hom = np.asarray(
            cv2.getPerspectiveTransform(self.marks.astype(np.float32),
                                        marks_px.astype(np.float32)),
            dtype=float,
        )
        areas = np.array([cv2.contourArea(blobs[i]) for i in used])
        if areas.max() > 2.5 * areas.min():
            raise CameraError("the four outermost blobs differ in size: they are not the marks")
        if not np.all(np.isfinite(hom)) or abs(np.linalg.det(hom[:2, :2])) < 1e-9:
            raise CameraError("the marks found do not give a pixel map")
        # the map must keep the marks' order around the workspace (no mirror, no fold)
        a = self.marks - self.marks.mean(axis=0)
        b = marks_px - marks_px.mean(axis=0)
        nxt = [1, 2, 3, 0]
        cross_m = a[:, 0] * a[nxt, 1] - a[:, 1] * a[nxt, 0]
        cross_p = b[:, 0] * b[nxt, 1] - b[:, 1] * b[nxt, 0]
        if not (np.all(cross_m > 0) and np.all(cross_p < 0)):
            raise CameraError("the marks found are not in the expected order around the image")
        span_m = np.linalg.norm(self.marks[2] - self.marks[0])
        span_p = np.linalg.norm(marks_px[2] - marks_px[0])
        dark_level = float(np.median(smooth[mask > 0]))  # the dark blobs only: few pixels
        threshold = np.clip((background + dark_level) / 2, 0, 255).astype(np.uint8)
        cal = Calibration(hom, marks_px, background.astype(np.float32), threshold,
                          3 * sigma, float(span_m / span_p))
        self.calibration = cal
        return cal

    def warm_up(self) -> None:
        """Run the OpenCV calls once on a blank image, so that the first real image does not
        pay their first-call cost (nothing is kept)."""
        w, h = self.size
        blank = np.full((h, w), 128, np.uint8)
        try:
            self.calibrate(blank)
        except CameraError:
            pass
        cv2.findContours(cv2.compare(blank, blank, cv2.CMP_LT), cv2.RETR_EXTERNAL,
                         cv2.CHAIN_APPROX_SIMPLE)
        cv2.moments(np.zeros((8, 8), np.float32))
        self.calibration = None

    # -------------------------------------------------------------- detection

    def detect(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(centres (n, 2) in pixels, areas (n,))`` of the object-sized dark blobs."""
        img = self._check(image)
        cal = self.calibration if self.calibration is not None else self.calibrate(img)
        h, w = img.shape
        mask = cv2.compare(img, cal.threshold, cv2.CMP_LT)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        s = self.settings
        rpx = self.radii / cal.pixel
        lo = s.min_area * math.pi * float(rpx.min()) ** 2
        hi = s.max_area * math.pi * float(rpx.max()) ** 2
        gate_marks = 0.5 * float(rpx.min())
        g = s.grow
        kernel = np.ones((2 * g + 1, 2 * g + 1), np.uint8)
        centres, areas = [], []
        for c in contours:
            x, y, bw, bh = cv2.boundingRect(c)
            if bw * bh < lo or bw * bh > 4 * hi:
                continue
            rows = slice(max(0, y - g), min(h, y + bh + g))
            cols = slice(max(0, x - g), min(w, x + bw + g))
            own = np.zeros((rows.stop - rows.start, cols.stop - cols.start), np.uint8)
            cv2.drawContours(own, [c], 0, 255, -1, offset=(cols.start * -1, rows.start * -1))
            area = float(cv2.countNonZero(own))
            if not lo <= area <= hi:
                continue
            # grown over the blurred edge, but not onto a neighbour's blob
            blob = (cv2.dilate(own, kernel) > 0) & ((mask[rows, cols] == 0) | (own > 0))
            centre = _weighted_centre(img, cal.background, blob, rows, cols, cal.floor)
            if centre is None:
                continue
            if np.min(np.hypot(*(cal.marks_px - np.asarray(centre)).T)) < gate_marks:
                continue  # a mark
            centres.append(centre)
            areas.append(area)
        return np.asarray(centres, dtype=float).reshape(-1, 2), np.asarray(areas, dtype=float)

    def positions(
        self, image: np.ndarray, predicted: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(positions (M, 2) m, valid (M,))`` of the objects in ``image``.

        ``predicted (M, 2)``: where the objects are expected (default: where they were last
        found). An image the camera cannot calibrate on gives no valid object (and the next
        image is tried again); an image of the wrong size raises :class:`CameraError`.
        """
        m = len(self.radii)
        img = self._check(image)
        out = np.full((m, 2), np.nan)
        valid = np.zeros(m, dtype=bool)
        try:
            centres, _ = self.detect(img)
        except CameraError:
            if self.calibration is None:
                return out, valid
            raise
        cal = self.calibration
        assert cal is not None
        guess = predicted if predicted is not None else self._last
        if len(centres) == 0 and guess is not None:
            return out, valid
        if guess is None:
            raise ValueError("Camera.positions needs the predicted positions the first time")
        found = apply_homography(np.linalg.inv(cal.homography), centres)
        guess = np.asarray(guess, dtype=float)[:, :2]
        cost = np.linalg.norm(guess[:, None, :] - found[None, :, :], axis=2)
        cost = np.where(np.isfinite(cost), cost, 1e9)
        rows, cols = linear_sum_assignment(cost)
        for i, j in zip(rows, cols, strict=True):
            if cost[i, j] <= self.settings.gate:
                out[i], valid[i] = found[j], True
        last = guess.copy() if self._last is None else self._last.copy()
        last[valid] = out[valid]
        self._last = last
        return out, valid
