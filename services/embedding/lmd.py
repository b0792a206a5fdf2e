"""Local map descriptor: the invariant reference frame by hue-entropy minimisation.

docs/design.md §4; paper, section "Invariant Reference Coordinate System".

Input maps
----------
uint8 RGB (N, S, S, 3), egocentric: the robot at the centre pixel ``c = (S-1)/2``, its heading
up (row 0 is ahead), its left on the left (a top-down view), black = unknown. A pixel
``(row, col)`` sits at robot-frame ``forward = c - row``, ``left = c - col`` (pixels) and at
angle ``theta = atan2(left, forward)``, degrees counter-clockwise from the heading.

Sign convention of phi
----------------------
``phi`` (degrees, counter-clockwise, robot frame, in [0, 360)) is the direction, seen from the
robot, of the canonical frame's forward axis. The canonical map is the local map expressed in
that frame: rotating the map's frame by phi gives the canonical map, so the canonical pixel at
canonical angle ``b`` shows what the local map shows at robot-frame angle ``b + phi`` (as a
picture, the content turns clockwise by phi). Consequences, both tested:

- an image of the map whose content is turned counter-clockwise by ``a`` degrees yields
  ``phi + a``;
- a robot at world heading ``psi`` gets ``psi + phi`` = the world direction of the canonical
  axis, the same for every heading at one place (up to noise and resampling).

A direction ``theta`` in the robot frame is ``theta - phi`` in the canonical frame. For the 13
actions see :func:`protocol.actions.robot_to_canonical_actions` (part of the wire contract: a
foreign student needs the same convention).

Entropy and the reference region
--------------------------------
Hue is OpenCV's ``COLOR_RGB2HSV_FULL`` hue, integers 0..255 (the paper's M = 255: 256 bins),
counted over the known (non-black) pixels only; achromatic pixels get OpenCV's hue 0. For a
candidate ``phi`` the reference region is a fixed, *weighted* part of the canonical map: pixel
``p`` at canonical angle ``d`` (its robot-frame angle minus phi) counts with weight ``w(d)``,
and ``H(phi) = -sum_j p_j log2 p_j`` of the weighted, L1-normalised hue histogram. The region
must not be the uniformly weighted disk (its histogram does not change with rotation).

Default: the *cardioid* window ``w(d) = cos^2(d / 2) = (1 + cos d) / 2`` over the whole disk
(``window="cos"``, ``sector_deg=360``): weight 1 straight ahead, 1/2 to the sides, 0 behind -- a
soft forward half-disk. The histogram is smoothed with a pseudo-count ``alpha`` (300 pixels of a
51x51 map, scaled by (S/51)^2) on every hue present anywhere in the map, a Dirichlet-smoothed
estimate. Why these (hard sectors and the plain histogram were measured): docs/decisions.md.

``phi`` runs over multiples of ``step_deg`` (1 degree); pixels are binned by angle once, and
all candidates cost one ``np.bincount`` and one product with a (B x B) circulant weight matrix.
The minimum is chosen with a rotation-covariant tie-break: among angles within ``tol`` bits of
the minimum the longest circular run wins and its middle is taken; equal runs go to the one
whose centre sees the most known pixels, then to the smallest angle (the only non-covariant
rule, a last resort). A flat profile (a single hue) takes the direction with the most known
pixels.

Wall-aligned criteria (``criterion``, opt-in; the default stays the paper's entropy)
------------------------------------------------------------------------------------
The entropy's frame holds still under rotation but turns as the robot moves; the walls'
orientation modulo 90 degrees is a property of the world, not of the robot's position
(measurements: docs/decisions.md). ``criterion`` other than ``"entropy"`` splits phi into

- the wall axis ``a0`` in [0, 90) (:func:`wall_axis`): the angle of
  ``sum |g| exp(4 i theta_g)`` over the Sobel gradients ``g`` of the R, G, B channels at the
  pixels whose 3x3 neighbourhood is known (unknown edges -- shadows, the disk's rim -- would
  add radial orientations), divided by 4: walls at theta and theta + 90 agree;
- the quadrant ``k``: phi = a0 + 90 k, chosen by
  - ``"walls_entropy"``: the least hue entropy of this reference region among the four
    candidates (the paper's criterion restricted to the wall axes; ties take the first);
  - ``"walls_dipole"``: the largest projection of the *chroma dipole*
    ``m = sum_p (g_p - mean g) x_p`` on the candidate, where ``x_p`` is the pixel's
    robot-frame position (forward + i left) and ``g = s cos(h)`` its HSV saturation times the
    cosine of its hue (red positive, cyan negative), over the known pixels. Centred, the
    dipole does not depend on where the robot stands among content that stays visible (it
    changes only with what enters or leaves the view), so it is nearly constant over a room,
    unlike any direction seen from the robot;

  - ``"walls_compass"``: a small CNN trained per workspace scores the four candidates
    (:mod:`services.embedding.compass`); it is a model, so :func:`find_phi` takes it as the
    ``compass`` argument (the LMD artefact carries it);

and falls back to the entropy criterion where a map has no edges (``a0`` undefined) and, for
``"walls_dipole"``, to ``"walls_entropy"`` where the dipole vanishes (a single colour). phi
is then a real number (not a multiple of ``step_deg``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import cv2
import numpy as np

HUE_BINS = 256
N_HEADINGS = 12


@dataclass(frozen=True)
class ReferenceRegion:
    """Where the entropy is measured, in the canonical frame, and how phi is searched."""

    sector_deg: float = 360.0
    """total width of the forward window, degrees (with ``window="box"``, 180 = the forward
    half-disk, and 360 would be the rotation-invariant whole disk; with ``"cos"``, 360 is the
    cardioid)."""
    r_min: float = 0.0
    """inner radius of the region, as a fraction of the disk radius."""
    r_max: float = 1.0
    """outer radius of the region, as a fraction of the disk radius."""
    window: str = "cos"
    """how pixels are weighted by their canonical angle d: "box" (1 inside the sector, a hard
    sector) or "cos" (cos^2(pi d / sector_deg) inside it, a soft sector of the same total width
    that makes H a smooth function of phi)."""
    step_deg: float = 1.0
    """spacing of the candidate angles, degrees (must divide 360)."""
    smooth_deg: float = 0.0
    """half-width of the circular box that smooths H over angle before the minimum, degrees."""
    tol: float = 1e-9
    """entropies within this many bits of the minimum count as ties."""
    alpha: float = 300.0
    """pseudo-count added to every hue present anywhere in the map, in pixels of a 51x51 map
    (scaled by (S/51)^2): a Dirichlet-smoothed entropy estimate; 0 = the plain histogram."""
    criterion: str = "entropy"
    """how phi is chosen: "entropy" (the paper's arg-min of the hue entropy over all angles),
    "walls_entropy", "walls_dipole" or "walls_compass" (phi on the wall axes, a0 + 90 k;
    module docstring)."""

    def to_dict(self) -> dict:
        d = {"sector_deg": self.sector_deg, "r_min": self.r_min, "r_max": self.r_max, "window": self.window,
             "step_deg": self.step_deg, "smooth_deg": self.smooth_deg, "tol": self.tol, "alpha": self.alpha}
        if self.criterion != "entropy":  # only when set: the regions of existing caches keep their key
            d["criterion"] = self.criterion
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ReferenceRegion":
        return cls(**{k: (str(v) if k in _STR_FIELDS else float(v)) for k, v in d.items() if k in cls.__dataclass_fields__})


_STR_FIELDS = ("window", "criterion")
CRITERIA = ("entropy", "walls_entropy", "walls_dipole", "walls_compass")
LEARNED_CRITERIA = ("walls_compass",)
"""criteria that need a trained model (``find_phi``'s ``compass``)"""

CompassFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``compass(maps uint8 (N, S, S, 3), a0 (N,)) -> phi (N,)`` degrees, robot frame: a trained
frame chooser (:func:`services.embedding.compass.phi_fn`), handed the wall axis that
:func:`find_phi` has already found."""


DEFAULT_REGION = ReferenceRegion()
"""The default region (module docstring; why: docs/decisions.md)."""


@dataclass(frozen=True)
class _Tables:
    n_bins: int
    window: int
    pix_bin: np.ndarray  # (S*S,) angle bin of each region pixel, -1 outside the region
    disk: np.ndarray  # (S*S,) bool: inside the field-of-view disk
    circ: np.ndarray  # (B, B) float64: circ[b, a] = weight of angle bin b in the region at phi = a


@lru_cache(maxsize=16)
def _tables(size: int, region: ReferenceRegion) -> _Tables:
    n_bins = int(round(360.0 / region.step_deg))
    if abs(n_bins * region.step_deg - 360.0) > 1e-9:
        raise ValueError(f"step_deg must divide 360, got {region.step_deg}")
    window = int(round(region.sector_deg / region.step_deg))
    if not 1 <= window <= n_bins:
        raise ValueError(f"sector_deg must be in [step_deg, 360], got {region.sector_deg}")
    c = (size - 1) / 2.0
    rows, cols = np.mgrid[0:size, 0:size]
    fwd = (c - rows).ravel()
    left = (c - cols).ravel()
    rad = np.hypot(fwd, left)
    theta = np.degrees(np.arctan2(left, fwd)) % 360.0
    b = np.floor(theta / region.step_deg).astype(np.int64) % n_bins
    r_disk = c
    inside = (rad > 0) & (rad >= region.r_min * r_disk) & (rad <= region.r_max * r_disk + 0.5)
    pix_bin = np.where(inside, b, -1)
    # weight of bin b (centre (b + 0.5) step) for the region centred at a * step
    centre = (np.arange(n_bins) + 0.5) * region.step_deg
    d = (centre[:, None] - np.arange(n_bins)[None, :] * region.step_deg + 180.0) % 360.0 - 180.0
    half = region.sector_deg / 2.0
    if region.window == "box":
        # exactly ``window`` bins: a - W//2 .. a - W//2 + W - 1 (d measured to the bin centre)
        off = (np.arange(n_bins)[:, None] - np.arange(n_bins)[None, :]) % n_bins
        off = np.where(off >= n_bins - window // 2, off - n_bins, off)
        circ = ((off >= -(window // 2)) & (off < window - window // 2)).astype(np.float64)
    elif region.window == "cos":
        circ = np.where(np.abs(d) < half, np.cos(np.pi * d / region.sector_deg) ** 2, 0.0)
    else:
        raise ValueError(f"window must be 'box' or 'cos', got {region.window!r}")
    return _Tables(n_bins, window, pix_bin, rad <= r_disk + 0.5, circ)


def hue_known(maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(hue uint8 (N, S*S) in 0..255, known bool (N, S*S)) of RGB maps (N, S, S, 3)."""
    maps = _check_maps(maps)
    n, s = maps.shape[:2]
    if n == 0:
        return np.zeros((0, s * s), np.uint8), np.zeros((0, s * s), bool)
    hsv = cv2.cvtColor(np.ascontiguousarray(maps.reshape(n * s, s, 3)), cv2.COLOR_RGB2HSV_FULL)
    hue = hsv[..., 0].reshape(n, s * s)
    known = maps.reshape(n, s * s, 3).any(axis=2)
    return hue, known


def entropy_profile(maps: np.ndarray, region: ReferenceRegion = DEFAULT_REGION,
                    chunk: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Hue entropy (bits) of the reference region at every candidate phi.

    Returns ``(H (N, B) float64, known (N, B) float64)``: entry ``[n, a]`` is for ``phi = a *
    step_deg``; ``known`` is the region's (weighted) count of known pixels. Unsmoothed.
    """
    maps = _check_maps(maps)
    n, s = maps.shape[:2]
    t = _tables(s, region)
    B = t.n_bins
    hue, known = hue_known(maps)
    H = np.empty((n, B))
    K = np.empty((n, B))
    for lo in range(0, n, chunk):
        hi = min(n, lo + chunk)
        m = hi - lo
        sel = known[lo:hi] & (t.pix_bin >= 0)[None, :]
        nn, pp = np.nonzero(sel)
        # Entropy depends on the counts only, not on which hue they sit in: number each map's
        # hues 0..k-1 (k = distinct hues in that map) to keep the arrays small.
        key = nn * HUE_BINS + hue[lo:hi][nn, pp]
        uniq, inv = np.unique(key, return_inverse=True)
        first = np.searchsorted(uniq, np.arange(m) * HUE_BINS)
        local = inv - first[nn]
        kmax = int(np.diff(np.append(first, len(uniq))).max()) if len(uniq) else 1
        idx = (nn * kmax + local) * B + t.pix_bin[pp]
        counts = np.bincount(idx, minlength=m * kmax * B).reshape(m * kmax, B).astype(np.float64)
        win = (counts @ t.circ).reshape(m, kmax, B)  # win[n, hue, a]: weighted count in region a
        K[lo:hi] = win.sum(axis=1)
        if region.alpha > 0:
            present = counts.reshape(m, kmax, B).sum(axis=2) > 0  # (m, kmax)
            win = win + region.alpha * (s / 51.0) ** 2 * present[:, :, None]
        tot = win.sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            slog = np.where(win > 0, win * np.log2(np.where(win > 0, win, 1.0)), 0.0).sum(axis=1)
            h = np.where(tot > 1e-12, np.log2(np.maximum(tot, 1e-12)) - slog / np.maximum(tot, 1e-12), np.log2(HUE_BINS))
        H[lo:hi] = np.maximum(h, 0.0)
    return H, K


def _smooth(H: np.ndarray, half_bins: int) -> np.ndarray:
    if half_bins <= 0:
        return H
    B = H.shape[1]
    w = 2 * half_bins + 1
    ext = np.concatenate([H[:, B - half_bins:], H, H[:, :half_bins]], axis=1)
    cs = np.concatenate([np.zeros((H.shape[0], 1)), np.cumsum(ext, axis=1)], axis=1)
    return (cs[:, w:] - cs[:, :-w]) / w


def _pick(H: np.ndarray, K: np.ndarray, tol: float) -> np.ndarray:
    """Index of the minimum of each row with the covariant tie-break (module docstring)."""
    n, B = H.shape
    hmin = H.min(axis=1, keepdims=True)
    cand = H <= hmin + tol
    out = np.argmin(H, axis=1)
    for r in np.nonzero(cand.sum(axis=1) > 1)[0]:
        c = cand[r]
        if c.all():
            # flat profile: fall back to the most known pixels, then the smallest angle
            out[r] = int(np.argmax(K[r]))
            continue
        # rotate so that index 0 is not a candidate: runs then do not wrap
        off = int(np.argmin(c))
        cc = np.roll(c, -off)
        d = np.diff(np.concatenate([[0], cc.astype(np.int8), [0]]))
        starts = np.nonzero(d == 1)[0]
        ends = np.nonzero(d == -1)[0]
        lens = ends - starts
        best = np.nonzero(lens == lens.max())[0]
        centres = (starts[best] + (lens[best] - 1) // 2 + off) % B
        if len(centres) > 1:
            k = K[r, centres]
            centres = centres[k == k.max()]
        out[r] = int(centres.min())
    return out


def find_phi(maps: np.ndarray, region: ReferenceRegion = DEFAULT_REGION,
             compass: CompassFn | None = None) -> np.ndarray:
    """phi (N,) degrees in [0, 360): the canonical frame of each map (module docstring).

    ``compass`` is the trained model of a learned criterion (``"walls_compass"``), required by it
    and refused by the others (a model handed to a rule it does not belong to is a bug)."""
    if region.criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {region.criterion!r}")
    maps = _check_maps(maps)
    if (region.criterion in LEARNED_CRITERIA) != (compass is not None):
        raise ValueError(f"criterion {region.criterion!r} " + ("needs a trained compass (services/embedding/compass.py)"
                                                               if compass is None else "takes no compass"))
    if region.criterion == "entropy":
        return _phi_entropy(maps, region)
    a0, strength = wall_axis(maps)
    if compass is not None:
        phi = np.asarray(compass(maps, a0), dtype=np.float64)
        if phi.shape != (len(maps),):
            raise ValueError(f"the compass returned phi of shape {phi.shape}, expected ({len(maps)},)")
        none = strength <= 1e-9
        if none.any():  # no edge: no wall axis to choose on, the entropy criterion (as the other rules)
            phi[none] = _phi_entropy(maps[none], region)
        return phi % 360.0
    cand = (a0[:, None] + 90.0 * np.arange(4)[None, :]) % 360.0  # (N, 4)
    n = len(maps)
    if region.criterion == "walls_dipole":
        m = chroma_dipole(maps)
        score = np.real(m[:, None] * np.exp(-1j * np.radians(cand)))
        k = np.argmax(score, axis=1)
        flat = np.abs(m) <= 1e-9
        if flat.any():
            k[flat] = _quadrant_by_entropy(maps[flat], cand[flat], region)
    else:
        k = _quadrant_by_entropy(maps, cand, region)
    phi = cand[np.arange(n), k]
    none = strength <= 1e-9
    if none.any():  # no edge inside the known area: the entropy criterion
        phi[none] = _phi_entropy(maps[none], region)
    return phi % 360.0


def _phi_entropy(maps: np.ndarray, region: ReferenceRegion) -> np.ndarray:
    H, K = entropy_profile(maps, region)
    Hs = _smooth(H, int(round(region.smooth_deg / region.step_deg)))
    a = _pick(Hs, K, region.tol)
    return (a * region.step_deg) % 360.0


def _quadrant_by_entropy(maps: np.ndarray, cand: np.ndarray, region: ReferenceRegion) -> np.ndarray:
    """Index (N,) of the candidate (N, 4) of least (smoothed) hue entropy of ``region``."""
    H, _ = entropy_profile(maps, region)
    Hs = _smooth(H, int(round(region.smooth_deg / region.step_deg)))
    idx = np.rint(cand / region.step_deg).astype(np.int64) % Hs.shape[1]
    return np.argmin(np.take_along_axis(Hs, idx, axis=1), axis=1)


def wall_axis(maps: np.ndarray, chunk: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """``(a0 (N,) degrees in [0, 90), strength (N,))``: the wall orientation modulo 90 degrees.

    ``a0`` is robot-frame, counter-clockwise from the heading (a wall along direction a0, or
    a0 + 90, ...): a quarter of the angle of ``sum |g| exp(4 i theta)`` over the Sobel
    gradients of the R, G, B channels at pixels whose 3x3 neighbourhood is known, theta the
    gradient's robot-frame angle. ``strength`` is that sum's modulus (0: no edges).
    """
    maps = _check_maps(maps)
    n = len(maps)
    a0 = np.zeros(n)
    strength = np.zeros(n)
    for lo in range(0, n, chunk):
        m = maps[lo:lo + chunk]
        img = m.astype(np.float32)
        known = m.any(axis=3)
        ok = known[:, 1:-1, 1:-1].copy()
        for dr in (0, 1, 2):
            for dc in (0, 1, 2):
                ok &= known[:, dr:dr + ok.shape[1], dc:dc + ok.shape[2]]
        # Sobel; image rows grow backwards and columns to the right: forward = -d/drow, left = -d/dcol
        col_d = (img[:, :-2, 2:] + 2 * img[:, 1:-1, 2:] + img[:, 2:, 2:]) - (img[:, :-2, :-2] + 2 * img[:, 1:-1, :-2] + img[:, 2:, :-2])
        row_d = (img[:, 2:, :-2] + 2 * img[:, 2:, 1:-1] + img[:, 2:, 2:]) - (img[:, :-2, :-2] + 2 * img[:, :-2, 1:-1] + img[:, :-2, 2:])
        gf, gl = -row_d, -col_d
        m2 = gf * gf + gl * gl
        a = gf * gf - gl * gl  # m2 cos 2theta
        b = 2 * gf * gl  # m2 sin 2theta
        inv = np.where(m2 > 0, 1.0 / np.maximum(m2, 1e-12) ** 1.5, 0.0) * ok[..., None]  # |g| e^{4i theta} = (a + ib)^2 / m2^1.5
        re = ((a * a - b * b) * inv).reshape(len(m), -1).sum(axis=1, dtype=np.float64)
        im = ((2 * a * b) * inv).reshape(len(m), -1).sum(axis=1, dtype=np.float64)
        a0[lo:lo + chunk] = (np.degrees(np.arctan2(im, re)) / 4.0) % 90.0
        strength[lo:lo + chunk] = np.hypot(re, im)
    return a0, strength


@lru_cache(maxsize=8)
def _positions(size: int) -> np.ndarray:
    c = (size - 1) / 2.0
    rows, cols = np.mgrid[0:size, 0:size]
    return ((c - rows) + 1j * (c - cols)).ravel()  # forward + i left, pixels


def chroma_dipole(maps: np.ndarray) -> np.ndarray:
    """Complex (N,): ``sum_p (g_p - mean g) (forward_p + i left_p)`` over the known pixels, with
    ``g = s cos(h)`` (HSV saturation in [0, 1] times the cosine of the hue); its angle is a
    robot-frame direction (counter-clockwise from the heading)."""
    maps = _check_maps(maps)
    n, s = maps.shape[:2]
    if n == 0:
        return np.zeros(0, complex)
    hsv = cv2.cvtColor(np.ascontiguousarray(maps.reshape(n * s, s, 3)), cv2.COLOR_RGB2HSV_FULL).reshape(n, s * s, 3)
    known = maps.reshape(n, s * s, 3).any(axis=2)
    g = hsv[..., 1].astype(np.float64) / 255.0 * _COS_HUE[hsv[..., 0]]
    g = np.where(known, g, 0.0)
    cnt = known.sum(axis=1)
    mean = g.sum(axis=1) / np.maximum(cnt, 1)
    g = np.where(known, g - mean[:, None], 0.0)
    return g @ _positions(s)


_COS_HUE = np.cos(2.0 * np.pi * np.arange(HUE_BINS) / HUE_BINS)


def rotate_frame(maps: np.ndarray, phi_deg) -> np.ndarray:
    """Express maps in a frame turned by ``phi_deg`` (CCW): canonical angle b <- robot angle b + phi.

    Nearest-neighbour resampling (no new colours); pixels outside the field-of-view disk, or
    whose source falls outside it, are black (unknown). ``rotate_frame(m, phi)`` with the phi
    of :func:`find_phi` is the canonical map; ``rotate_frame(m, -a)`` turns the picture's
    content counter-clockwise by ``a``.
    """
    maps = _check_maps(maps)
    n, s = maps.shape[:2]
    phi = np.broadcast_to(np.asarray(phi_deg, dtype=np.float64), (n,))
    t = _tables(s, ReferenceRegion())
    c = (s - 1) / 2.0
    rows, cols = np.mgrid[0:s, 0:s]
    fwd_c = (c - rows).ravel()[None, :]
    left_c = (c - cols).ravel()[None, :]
    ph = np.radians(phi)[:, None]
    cos, sin = np.cos(ph), np.sin(ph)
    fwd = cos * fwd_c - sin * left_c
    left = sin * fwd_c + cos * left_c
    src_r = np.rint(c - fwd).astype(np.int64)
    src_c = np.rint(c - left).astype(np.int64)
    ok = (src_r >= 0) & (src_r < s) & (src_c >= 0) & (src_c < s)
    src = np.where(ok, src_r * s + src_c, 0)
    ok &= t.disk[src] & t.disk[None, :]
    flat = maps.reshape(n, s * s, 3)
    out = np.take_along_axis(flat, src[:, :, None], axis=1)
    out[~ok] = 0
    return out.reshape(n, s, s, 3)


def canonicalise(maps: np.ndarray, region: ReferenceRegion = DEFAULT_REGION,
                 compass: CompassFn | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(phi_deg (N,), canonical maps uint8 (N, S, S, 3))`` for RGB local maps (N, S, S, 3)
    (``compass``: see :func:`find_phi`)."""
    phi = find_phi(maps, region, compass)
    return phi, rotate_frame(maps, phi)


def _check_maps(maps) -> np.ndarray:
    maps = np.asarray(maps)
    if maps.ndim == 3:
        maps = maps[None]
    if maps.ndim != 4 or maps.shape[1] != maps.shape[2] or maps.shape[3] != 3 or maps.dtype != np.uint8:
        raise ValueError(f"local maps must be uint8 (N, S, S, 3), got {maps.dtype} {maps.shape}")
    return maps
