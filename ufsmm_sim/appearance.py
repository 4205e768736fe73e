"""Image statistics of a robot frame, the same measurement for the rig's frames and the twin's
(issue 14, item 5).

:func:`frame_statistics` segments a frame by HSV classes (the spring, one fiducial) and the
backlight (unsaturated pixels brighter than ``BACKGROUND_FLOOR`` x the frame's 95th grey
percentile), and returns, in grey levels (OpenCV's BGR -> grey weights) and pixels:

``background``
    median grey level of the backlight;
``gradient``
    magnitude of the least-squares plane through the backlight's grey levels, DN per 100 px;
``spring_contrast`` / ``fiducial_contrast``
    ``(background - median grey of the class) / background``;
``fiducial_diameter``
    the fiducial's size at half contrast, px (:func:`half_contrast_diameter`): the equivalent
    diameter ``sqrt(4 A / pi)`` of the region around the fiducial whose chroma along the
    fiducial's own colour is above half its peak. It depends on the image alone, so the rig's
    and the twin's are the same measurement; the HSV class only finds the fiducial;
``fiducial_mask_diameter``
    equivalent diameter of the fiducial's HSV class (its largest component), px: what each
    image's tuned thresholds take in, so it compares only images classified alike;
``edge_sigma``
    softness of the robot silhouette's outer edges, px (:func:`edge_sigma_px`): the median
    Gaussian sigma of erf fits across its near-vertical left and right edges;
``spring_span``
    horizontal extent of the spring class, px;
``robot_width``
    outer width of the robot's dark silhouette, px (:func:`robot_width_px`): the frame's
    scale, since the paper gives the robot's width (W1 = 719-735 um) and the twin draws 730.

:func:`twin_crop_like_reference` renders a twin frame and cuts and resamples it to the scale
of a reference crop (the robot's width sets it), so that both go through
:func:`frame_statistics` at the same pixel size. The spring's span would not do: the rig's
meander reaches past its frame (Fig. 6c: 88 px against a 78 px robot), the twin's sits
inside its window (611 of 730 um), so scaling by it shrank the rig's pixels by 1.36.
"""

from __future__ import annotations

import cv2
import numpy as np

BACKGROUND_FLOOR = 0.8
"""Backlight pixels are at least this fraction of the frame's 95th grey percentile."""

BACKGROUND_MAX_SATURATION = 40
"""Backlight pixels have an HSV saturation below this (keeps out coloured annotations)."""

SILHOUETTE_LEVEL = 0.5
"""Silhouette pixels are darker than this fraction of the frame's 95th grey percentile (the
half-level edge of a blurred dark body against the backlight)."""

STAT_NAMES = (
    "background",
    "gradient",
    "spring_contrast",
    "fiducial_contrast",
    "fiducial_diameter",
    "edge_sigma",
)

EDGE_MAX_SLOPE = 0.36
"""Edge rows are used where the edge leans at most this many px per row (20 degrees)."""

EDGE_FLANK = 6
"""An edge fit takes this many px on each side of the edge's first silhouette pixel."""

HALF_CONTRAST_WINDOW = 2.0
"""The half-contrast measurement looks within this many class-mask diameters of the
fiducial's centre; its surround (the baseline) is the ring from 1.0 to this many."""

CROP_SUPERSAMPLE = 4
"""A twin crop is sampled this much finer than the reference's pixels, then area-averaged."""

HALF_CONTRAST_UPSAMPLE = 8
"""The contrast is interpolated on a lattice this much finer than the pixels'."""


def _mask(hsv: np.ndarray, boxes) -> np.ndarray:
    m = np.zeros(hsv.shape[:2], np.uint8)
    for lo, hi in boxes:
        m |= cv2.inRange(hsv, np.array(lo), np.array(hi))
    return cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)) > 0


def _largest(mask: np.ndarray) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8))
    if n < 2:
        raise ValueError("class not found in the frame")
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def robot_width_px(rgb: np.ndarray) -> float:
    """Outer width of the robot's silhouette, px.

    The largest connected region darker than ``SILHOUETTE_LEVEL`` x the 95th grey percentile
    (the robot's silicon frame and body; annotation digits and the pink spring are separate
    or lighter); its horizontal extent in each row, and the median of the widest quarter of
    rows (the rails and the body's widest band; the rig's outline is irregular, so one row's
    extent would not do).

    Parameters
    ----------
    rgb : ndarray, shape (h, w, 3), uint8
        A frame with the robot upright (probe up), as Fig. 6c.

    Returns
    -------
    float
        Width in px.
    """
    grey = cv2.cvtColor(np.asarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float64)
    dark = grey < SILHOUETTE_LEVEL * np.percentile(grey, 95)
    body = _largest(dark)
    rows = np.nonzero(body.any(axis=1))[0]
    extent = np.array([np.ptp(np.nonzero(body[r])[0]) + 1 for r in rows], float)
    widest = np.sort(extent)[-max(1, len(extent) // 4) :]
    return float(np.median(widest))


def frame_statistics(rgb: np.ndarray, spring_hsv, fiducial_hsv) -> dict[str, float]:
    """The statistics of the module docstring for one frame.

    Parameters
    ----------
    rgb : ndarray, shape (h, w, 3), uint8
    spring_hsv, fiducial_hsv : list of ((h, s, v), (h, s, v))
        OpenCV HSV boxes of the spring and of the fiducial measured.

    Returns
    -------
    dict
        ``STAT_NAMES``, ``fiducial_mask_diameter``, ``spring_span`` and ``robot_width``
        (px), ``gradient_deg`` (direction of increasing backlight, image degrees: 0 =
        +column, 90 = +row) and ``spring_centroid`` ((col, row) of the spring's pixels).
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be an (h, w, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float64)
    spring = _largest_pair(_mask(hsv, spring_hsv))
    fid = _largest(_mask(hsv, fiducial_hsv))
    bright = grey >= BACKGROUND_FLOOR * np.percentile(grey, 95)
    bg = bright & (hsv[..., 1] < BACKGROUND_MAX_SATURATION)
    # away from edges: the backlight's own level, not the rims of dark bodies
    bg = cv2.erode(bg.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    if bg.sum() < 100:
        raise ValueError("too little backlight in the frame")
    rows, cols = np.nonzero(bg)
    a = np.c_[cols, rows, np.ones(len(cols))]
    coef, *_ = np.linalg.lstsq(a, grey[rows, cols], rcond=None)
    background = float(np.median(grey[bg]))
    xs = np.nonzero(spring.any(axis=0))[0]
    return {
        "background": background,
        "gradient": float(np.hypot(coef[0], coef[1]) * 100),
        "spring_contrast": (background - float(np.median(grey[spring]))) / background,
        "fiducial_contrast": (background - float(np.median(grey[fid]))) / background,
        "fiducial_diameter": half_contrast_diameter(rgb, fid),
        "fiducial_mask_diameter": float(np.sqrt(4 * fid.sum() / np.pi)),
        "edge_sigma": edge_sigma_px(rgb),
        "spring_span": float(xs.max() - xs.min() + 1),
        "robot_width": robot_width_px(rgb),
        "gradient_deg": float(np.degrees(np.arctan2(coef[1], coef[0]))),
        "spring_centroid": tuple(float(v) for v in np.argwhere(spring).mean(axis=0)[::-1]),
    }


def _edge_fit(line: np.ndarray, i: int, run: int) -> tuple[float, float]:
    """Erf fit across one dark edge: ``line`` bright before index ``i`` (the first dark
    pixel), dark for ``run`` px from it. Returns (edge position px, sigma px)."""
    from scipy.optimize import least_squares
    from scipy.special import erf

    f = EDGE_FLANK
    seg = line[i - f : i + min(run, f + 2)]
    x = np.arange(len(seg), dtype=np.float64) - f
    hi, lo = float(np.median(line[i - f : i - 3])), float(np.median(seg[f + 2 :]))

    def residual(p):
        x0, sigma, a, b = p
        return b + (a - b) * 0.5 * (1 - erf((x - x0) / (np.sqrt(2) * sigma))) - seg

    fit = least_squares(
        residual, [-0.5, 1.0, hi, lo], bounds=([-f + 2, 0.2, 0, 0], [3, f / 2, 300, 300])
    )
    return i + float(fit.x[0]), float(fit.x[1])


def edge_sigma_px(rgb: np.ndarray) -> float:
    """Softness of the robot silhouette's outer left and right edges, px.

    The silhouette is :func:`robot_width_px`'s. In each row, its outermost pixel on each
    side starts an edge when the dark run is at least ``EDGE_FLANK + 2`` px and the
    backlight before it at least 0.4 of the 95th grey percentile brighter: a Gaussian-blurred
    step (erf, free position, sigma, levels) is fitted over ``EDGE_FLANK`` px each side.
    Rows whose edge leans by at most :data:`EDGE_MAX_SLOPE` px per row (from the fitted
    positions of the rows above and below) give ``sigma / sqrt(1 + slope^2)``, the sigma
    across the edge; the median over them is returned. An area-sampled edge of blur sigma
    reads ``sqrt(sigma^2 + 1/12)`` (the pixel's own width; tests: random straight edges
    leaning 0-19 degrees).

    Parameters
    ----------
    rgb : ndarray, shape (h, w, 3), uint8

    Returns
    -------
    float
        Median sigma, px.

    Raises
    ------
    ValueError
        Fewer than 5 usable edge rows.
    """
    grey = cv2.cvtColor(np.asarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float64)
    top = np.percentile(grey, 95)
    body = _largest(grey < SILHOUETTE_LEVEL * top)
    width = grey.shape[1]
    f = EDGE_FLANK
    found: list[dict[int, tuple[float, float]]] = [{}, {}]
    for r in np.nonzero(body.any(axis=1))[0]:
        for side in (0, 1):
            line = grey[r] if side == 0 else grey[r][::-1]
            b = body[r] if side == 0 else body[r][::-1]
            i = int(np.argmax(b))
            run = width - i if b[i:].all() else int(np.argmin(b[i:]))
            if run < f + 2 or i < f + 1:
                continue
            if np.median(line[i - f : i - 3]) - np.median(line[i + 2 : i + f + 2]) < 0.4 * top:
                continue
            found[side][int(r)] = _edge_fit(line, i, run)
    sigmas = []
    for d in found:
        for r, (_, sigma) in d.items():
            if r - 1 in d and r + 1 in d:
                slope = (d[r + 1][0] - d[r - 1][0]) / 2
                if abs(slope) <= EDGE_MAX_SLOPE:
                    sigmas.append(sigma / np.sqrt(1 + slope**2))
    if len(sigmas) < 5:
        raise ValueError(f"only {len(sigmas)} usable silhouette edge rows (need 5)")
    return float(np.median(sigmas))


def half_contrast_diameter(rgb: np.ndarray, mask: np.ndarray) -> float:
    """Size of a round colour feature at half contrast: its full width at half maximum.

    Each pixel's chroma (its RGB less its own grey, ``c - mean(c)``, so any grey, dark
    silicon or bright backlight alike, is 0) is projected on the feature's colour: the unit
    chroma of its centre (median of the pixels within a quarter of the mask's diameter of
    the mask's centroid) less the surround's (median over the ring from 1 to
    :data:`HALF_CONTRAST_WINDOW` mask diameters). The region connected to the centre where
    the projection exceeds half the centre's gives ``sqrt(4 A / pi)``. The contrast is
    linear in the image's values, and a symmetric blur moves a straight edge's half level
    nowhere, so this reads a blurred disc's drawn diameter whatever the blur and whatever
    thresholds found it (tests: discs of known size under blur and noise).

    Parameters
    ----------
    rgb : ndarray, shape (h, w, 3), uint8
    mask : ndarray, shape (h, w), bool
        The feature's class mask (its centroid and size place the measurement).

    Returns
    -------
    float
        Diameter, px.

    Raises
    ------
    ValueError
        An empty mask, a window that leaves the image, or a feature with no colour against
        its surround.
    """
    mask = np.asarray(mask, bool)
    if not mask.any():
        raise ValueError("empty feature mask")
    rows, cols = np.nonzero(mask)
    rc, cc = rows.mean(), cols.mean()
    d_mask = np.sqrt(4 * mask.sum() / np.pi)
    half = int(np.ceil(HALF_CONTRAST_WINDOW * d_mask))
    r0, c0 = int(round(rc)) - half, int(round(cc)) - half
    h, w = mask.shape
    if r0 < 0 or c0 < 0 or r0 + 2 * half + 1 > h or c0 + 2 * half + 1 > w:
        raise ValueError("the feature is too near the image's edge to measure its surround")
    win = np.asarray(rgb, np.float64)[r0 : r0 + 2 * half + 1, c0 : c0 + 2 * half + 1]
    chroma = win - win.mean(axis=2, keepdims=True)
    yy, xx = np.mgrid[r0 : r0 + 2 * half + 1, c0 : c0 + 2 * half + 1]
    rr = np.hypot(yy - rc, xx - cc)
    surround = np.median(chroma[(rr >= d_mask) & (rr <= HALF_CONTRAST_WINDOW * d_mask)], axis=0)
    centre = np.median(chroma[rr <= d_mask / 4], axis=0) - surround
    norm = float(np.linalg.norm(centre))
    if norm < 1.0:
        raise ValueError("the feature has no colour against its surround")
    proj = (chroma - surround) @ (centre / norm)
    # the half level is found between pixel centres by linear interpolation (a finer
    # lattice): counting whole pixels would add the lattice's own error, up to ~0.4 px on a
    # 13 px disc, depending on where the disc's centre falls in its pixel
    k = HALF_CONTRAST_UPSAMPLE
    fine = cv2.resize(proj, None, fx=k, fy=k, interpolation=cv2.INTER_LINEAR)
    above = (fine > norm / 2).astype(np.uint8)
    _, labels = cv2.connectedComponents(above)
    seed = labels[int((rc - r0 + 0.5) * k), int((cc - c0 + 0.5) * k)]
    if seed == 0:
        raise ValueError("the feature's centre is below its own half contrast")
    return float(np.sqrt(4 * np.count_nonzero(labels == seed) / (np.pi * k * k)))


def twin_crop_like_reference(sim, pose, ref_shape, ref_stats: dict, spring_hsv) -> np.ndarray:
    """A twin frame of ``sim`` at ``pose`` cut and resampled like a reference crop.

    Parameters
    ----------
    sim : SimBackend
    pose : (x, y, theta)
        Robot pose, m and rad (theta 0: probe up, body fiducial right, as Fig. 6c).
    ref_shape : (h, w)
        Size of the reference crop, px.
    ref_stats : dict
        :func:`frame_statistics` of the reference: its robot's width sets the scale, its
        spring's centroid the place.
    spring_hsv : HSV boxes of the twin's spring (its centroid places the crop).

    Returns
    -------
    ndarray, shape ref_shape + (3,), uint8
    """
    sim.reset(pose=pose)
    rgb = sim.camera.grab().rgb
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    spring = _largest_pair(_mask(hsv, spring_hsv))
    scale = ref_stats["robot_width"] / robot_width_px(rgb)  # ref px per twin px
    anchor = np.argwhere(spring).mean(axis=0)[::-1]
    ref_anchor = ref_stats["spring_centroid"]
    h, w = ref_shape
    c0 = anchor[0] - ref_anchor[0] / scale
    r0 = anchor[1] - ref_anchor[1] / scale
    ci, ri = int(np.floor(c0)), int(np.floor(r0))
    cw, rh = int(np.ceil(w / scale)) + 2, int(np.ceil(h / scale)) + 2
    win = rgb[ri : ri + rh, ci : ci + cw]
    if win.shape[:2] != (rh, cw):
        raise ValueError("the reference window falls outside the twin frame: move the pose")
    # sub-pixel offset and scale in one affine map onto a lattice CROP_SUPERSAMPLE times finer
    # than the reference's, then each reference pixel the mean of its k x k: area averaging,
    # as a figure's downscale does. Bilinear sampling straight onto the reference's pixels
    # (1.5 twin px apart) would blur an edge more or less by where it falls between samples:
    # the edges' width differed 1.2x between two places of the robot
    k = CROP_SUPERSAMPLE
    m = np.array(
        [[scale * k, 0.0, -(c0 - ci) * scale * k], [0.0, scale * k, -(r0 - ri) * scale * k]]
    )
    # a fine pixel's centre (j + 0.5) / k - 0.5 in reference px: shift so the fine lattice
    # tiles the reference pixels exactly
    m[:, 2] += 0.5 * (k - 1)
    fine = cv2.warpAffine(win, m, (w * k, h * k), flags=cv2.INTER_LINEAR)
    return cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA)


def _largest_pair(mask: np.ndarray) -> np.ndarray:
    """The two largest components (the twin's two meanders, split by the stem)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8))
    if n < 2:
        raise ValueError("spring not found in the frame")
    order = 1 + np.argsort(stats[1:, cv2.CC_STAT_AREA])[::-1][:2]
    return np.isin(labels, order)
