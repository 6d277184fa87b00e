"""Training augmentation: homographic warps of inputs *and* labels, and event-level noise.

Two families (issue 5, "Augmentation"):

* **Homographic** (SuperPoint / SuperEvent): a random plane-induced homography ``H`` maps pixel
  ``(x, y, 1)`` of the original view to the augmented view. The MCTS, the keypoint labels, the
  match labels and the semantic mask are warped *together* by :func:`warp_image` /
  :func:`warp_points`, and a validity mask marks the pixels that have a source inside the
  original image (the losses ignore the rest).

  .. math::

      H = T_c \\, P \\, T \\, R(\\theta) \\, S(s) \\, T_c^{-1},

  with ``T_c`` the translation to the image centre, ``R`` a rotation by
  ``θ ~ U(-θ_max, θ_max)``, ``S`` an isotropic scale ``s ~ U(1 - s_max, 1 + s_max)``, ``T`` a
  shift of up to ``translation_frac`` of the image size and ``P`` a perspective term with
  ``h_31, h_32 ~ U(-p, p) / max(H, W)``.

* **Event noise** on the event stream, before the MCTS is taken:

  - *contrast fluctuation* (:func:`contrast_fluctuation`): each pixel gets a contrast-threshold
    factor ``c ~ U(1 - a, 1 + a)``; with a threshold scaled by ``c`` a pixel fires ``1 / c`` times
    as often, so each of its events is kept with probability ``min(1, 1/c)`` and, where
    ``1/c > 1``, duplicated with probability ``1/c - 1``;
  - *timestamp quantisation* (:func:`quantize_timestamps`): ``t <- floor(t / q) · q``, the
    coarse clock of some sensors and of event-frame pipelines;
  - *defective pixels* (:func:`defective_pixels`): dead pixels drop all their events, hot pixels
    add Poisson events at ``hot_rate_hz``.

Pixel coordinates are ``(x, y)`` = (column, row) throughout. Random draws come from an explicit
``numpy.random.Generator`` so a sample's augmentation is a pure function of its seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from neurofeat.data.events import EventChunk

__all__ = [
    "EventNoiseConfig",
    "HomographyConfig",
    "apply_event_noise",
    "contrast_fluctuation",
    "defective_pixels",
    "quantize_timestamps",
    "sample_homography",
    "warp_image",
    "warp_points",
]


# --------------------------------------------------------------------------- homographies


@dataclass(frozen=True)
class HomographyConfig:
    """Ranges of the random homography (all symmetric around the identity).

    Attributes:
        max_rotation_deg: ``θ_max``, in-plane rotation bound in degrees.
        max_scale: ``s_max``, the scale is drawn in ``[1 - s_max, 1 + s_max]``.
        translation_frac: shift bound as a fraction of the image width / height.
        perspective: ``p``, bound of the perspective terms times ``max(H, W)``.
    """

    max_rotation_deg: float = 10.0
    max_scale: float = 0.1
    translation_frac: float = 0.05
    perspective: float = 0.1

    def __post_init__(self) -> None:
        for name in ("max_rotation_deg", "max_scale", "translation_frac", "perspective"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(
                    f"HomographyConfig.{name} must be a finite number >= 0, got {value!r}"
                )
        if self.max_scale >= 1:
            raise ValueError(f"HomographyConfig.max_scale must be < 1, got {self.max_scale!r}")
        if self.perspective >= 0.5:
            raise ValueError(
                f"HomographyConfig.perspective must be < 0.5 (the plane would fold), got "
                f"{self.perspective!r}"
            )


def sample_homography(
    height: int, width: int, config: HomographyConfig, rng: np.random.Generator
) -> np.ndarray:
    """A random homography ``[3, 3]`` float64 (original pixel -> augmented pixel), see above."""
    if height < 1 or width < 1:
        raise ValueError(f"height and width must be positive, got {height}x{width}")
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    theta = np.deg2rad(rng.uniform(-config.max_rotation_deg, config.max_rotation_deg))
    scale = rng.uniform(1.0 - config.max_scale, 1.0 + config.max_scale)
    tx, ty = rng.uniform(-1.0, 1.0, size=2) * config.translation_frac * np.array([width, height])
    px, py = rng.uniform(-1.0, 1.0, size=2) * config.perspective / max(height, width)
    c, s = np.cos(theta), np.sin(theta)
    to_centre = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]])
    similarity = np.array([[scale * c, -scale * s, tx], [scale * s, scale * c, ty], [0, 0, 1.0]])
    persp = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [px, py, 1.0]])
    back = np.array([[1.0, 0.0, cx], [0.0, 1.0, cy], [0.0, 0.0, 1.0]])
    return back @ persp @ similarity @ to_centre


def _check_homography(homography: object, batch: int) -> torch.Tensor:
    hom = torch.as_tensor(homography, dtype=torch.float64)
    if hom.dim() == 2:
        hom = hom[None].expand(batch, 3, 3)
    if tuple(hom.shape) != (batch, 3, 3):
        raise ValueError(
            f"homography must have shape [3, 3] or [B, 3, 3] with B = {batch}, got "
            f"{tuple(hom.shape)}"
        )
    if not torch.isfinite(hom).all():
        raise ValueError("homography contains non-finite values")
    return hom


def warp_points(xy: np.ndarray, homography: np.ndarray) -> np.ndarray:
    """Map pixel points ``[N, 2]`` (x, y) by ``homography`` ``[3, 3]``: ``x' ~ H [x, y, 1]^T``.

    Points mapped to or behind infinity (``w <= 0``) come out as NaN.
    """
    pts = np.asarray(xy, dtype=np.float64)
    if pts.size == 0:
        return np.zeros((0, 2))
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"xy must have shape [N, 2] as (x, y), got {pts.shape}")
    hom = np.asarray(homography, dtype=np.float64)
    if hom.shape != (3, 3):
        raise ValueError(f"homography must be 3x3, got {hom.shape}")
    mapped = np.concatenate([pts, np.ones((len(pts), 1))], axis=1) @ hom.T
    w = mapped[:, 2:]
    out = np.full((len(pts), 2), np.nan)
    ok = w[:, 0] > 1e-12
    out[ok] = mapped[ok, :2] / w[ok]
    return out


def warp_image(
    image: torch.Tensor, homography: np.ndarray | torch.Tensor, mode: str = "bilinear"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp images by ``homography`` (original pixel -> warped pixel) with inverse mapping.

    Each output pixel ``p`` reads the input at ``H^{-1} p`` (``grid_sample``,
    ``align_corners=True`` so pixel centres map exactly, zeros outside).

    Args:
        image: ``[B, C, H, W]`` or ``[C, H, W]`` floating tensor (MCTS, masks as float).
        homography: ``[3, 3]`` or ``[B, 3, 3]``.
        mode: ``"bilinear"`` (MCTS) or ``"nearest"`` (label masks).

    Returns:
        ``(warped, valid)``: ``warped`` like ``image``; ``valid`` bool ``[B, H, W]`` (``[H, W]``
        for a 3-D input), True where the source pixel lies inside the input.
    """
    if not isinstance(image, torch.Tensor) or not image.is_floating_point():
        raise TypeError(f"image must be a floating-point torch.Tensor, got {type(image).__name__}")
    if mode not in ("bilinear", "nearest"):
        raise ValueError(f"mode must be 'bilinear' or 'nearest', got {mode!r}")
    single = image.dim() == 3
    x = image[None] if single else image
    if x.dim() != 4:
        raise ValueError(f"image must be [B, C, H, W] or [C, H, W], got {tuple(image.shape)}")
    b, _, h, w = x.shape
    hom = _check_homography(homography, b)
    inv = torch.linalg.inv(hom)
    ys, xs = torch.meshgrid(
        torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij"
    )
    pts = torch.stack([xs, ys, torch.ones_like(xs)], dim=-1).reshape(-1, 3)  # [HW, 3]
    src = torch.einsum("bij,nj->bni", inv, pts)  # [B, HW, 3]
    z = src[..., 2]
    front = z > 1e-12
    sx = torch.where(front, src[..., 0] / torch.where(front, z, torch.ones_like(z)), -1e6)
    sy = torch.where(front, src[..., 1] / torch.where(front, z, torch.ones_like(z)), -1e6)
    valid = front & (sx >= -1e-6) & (sx <= w - 1 + 1e-6) & (sy >= -1e-6) & (sy <= h - 1 + 1e-6)
    gx = 2.0 * sx / max(w - 1, 1) - 1.0
    gy = 2.0 * sy / max(h - 1, 1) - 1.0
    grid = torch.stack([gx, gy], dim=-1).reshape(b, h, w, 2).to(device=x.device, dtype=x.dtype)
    warped = F.grid_sample(x, grid, mode=mode, padding_mode="zeros", align_corners=True)
    valid = valid.reshape(b, h, w).to(x.device)
    return (warped[0], valid[0]) if single else (warped, valid)


# --------------------------------------------------------------------------- event noise


@dataclass(frozen=True)
class EventNoiseConfig:
    """Event-level noise (each part disabled by a zero value).

    Attributes:
        contrast_fluctuation: ``a``, per-pixel threshold factor in ``[1 - a, 1 + a]``.
        timestamp_quantum_us: ``q``, timestamps are floored to multiples of ``q`` (0 = off).
        dead_pixel_fraction: fraction of pixels whose events are all dropped.
        hot_pixel_fraction: fraction of pixels that fire extra events.
        hot_pixel_rate_hz: event rate of a hot pixel.
    """

    contrast_fluctuation: float = 0.2
    timestamp_quantum_us: int = 0
    dead_pixel_fraction: float = 1e-3
    hot_pixel_fraction: float = 1e-4
    hot_pixel_rate_hz: float = 200.0

    def __post_init__(self) -> None:
        if not (0 <= self.contrast_fluctuation < 1):
            raise ValueError(
                "EventNoiseConfig.contrast_fluctuation must lie in [0, 1), got "
                f"{self.contrast_fluctuation!r}"
            )
        if isinstance(self.timestamp_quantum_us, bool) or not isinstance(
            self.timestamp_quantum_us, (int, np.integer)
        ):
            raise TypeError(
                "EventNoiseConfig.timestamp_quantum_us must be an int (microseconds), got "
                f"{self.timestamp_quantum_us!r}"
            )
        if self.timestamp_quantum_us < 0:
            raise ValueError(
                "EventNoiseConfig.timestamp_quantum_us must be >= 0, got "
                f"{self.timestamp_quantum_us}"
            )
        for name in ("dead_pixel_fraction", "hot_pixel_fraction"):
            if not (0 <= getattr(self, name) <= 1):
                raise ValueError(
                    f"EventNoiseConfig.{name} must lie in [0, 1], got {getattr(self, name)!r}"
                )
        if not (np.isfinite(self.hot_pixel_rate_hz) and self.hot_pixel_rate_hz >= 0):
            raise ValueError(
                f"EventNoiseConfig.hot_pixel_rate_hz must be >= 0, got {self.hot_pixel_rate_hz!r}"
            )


def _check_events(events: object) -> EventChunk:
    if not isinstance(events, EventChunk):
        raise TypeError(f"events must be a neurofeat.data.EventChunk, got {type(events).__name__}")
    return events


def _sorted(t: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray) -> EventChunk:
    order = np.argsort(t, kind="stable")
    return EventChunk.from_arrays(t[order], x[order], y[order], p[order])


def contrast_fluctuation(
    events: EventChunk, height: int, width: int, amplitude: float, rng: np.random.Generator
) -> EventChunk:
    """Per-pixel contrast-threshold change: keep / duplicate events with rate ``1 / c``.

    ``c ~ U(1 - amplitude, 1 + amplitude)`` per pixel. A duplicate gets the timestamp of its
    original (the extra crossing of a lower threshold falls between two recorded ones; at the
    MCTS's 1 ms resolution the same time is the simplest honest choice). Output is time-sorted.
    """
    ev = _check_events(events)
    if not (0 <= amplitude < 1):
        raise ValueError(f"amplitude must lie in [0, 1), got {amplitude!r}")
    if amplitude == 0 or len(ev) == 0:
        return ev
    factor = rng.uniform(1.0 - amplitude, 1.0 + amplitude, size=height * width)
    rate = 1.0 / factor[ev.y.astype(np.int64) * width + ev.x]
    u = rng.random(len(ev))
    keep = u < np.minimum(rate, 1.0)
    dup = rng.random(len(ev)) < np.maximum(rate - 1.0, 0.0)
    idx = np.concatenate([np.flatnonzero(keep), np.flatnonzero(dup & keep)])
    return _sorted(ev.t[idx], ev.x[idx], ev.y[idx], ev.p[idx])


def quantize_timestamps(events: EventChunk, quantum_us: int) -> EventChunk:
    """``t <- floor(t / quantum_us) * quantum_us`` (order preserved, so still time-sorted)."""
    ev = _check_events(events)
    if isinstance(quantum_us, bool) or not isinstance(quantum_us, (int, np.integer)):
        raise TypeError(f"quantum_us must be an int number of microseconds, got {quantum_us!r}")
    if quantum_us < 0:
        raise ValueError(f"quantum_us must be >= 0, got {quantum_us}")
    if quantum_us <= 1 or len(ev) == 0:
        return ev
    q = int(quantum_us)
    return EventChunk(ev.t // q * q, ev.x, ev.y, ev.p)


def defective_pixels(
    events: EventChunk,
    height: int,
    width: int,
    rng: np.random.Generator,
    *,
    dead_fraction: float,
    hot_fraction: float,
    hot_rate_hz: float,
    t_start_us: int,
    t_end_us: int,
) -> EventChunk:
    """Drop every event of dead pixels; add Poisson events of hot pixels in ``[t_start, t_end]``.

    Each hot pixel has one random polarity; its event count is ``Poisson(rate · duration)``.
    """
    ev = _check_events(events)
    n_pix = height * width
    if t_end_us < t_start_us:
        raise ValueError(f"t_end_us ({t_end_us}) must be >= t_start_us ({t_start_us})")
    n_dead = int(round(dead_fraction * n_pix))
    n_hot = int(round(hot_fraction * n_pix))
    if n_dead == 0 and n_hot == 0:
        return ev
    chosen = rng.choice(n_pix, size=min(n_pix, n_dead + n_hot), replace=False)
    dead, hot = chosen[:n_dead], chosen[n_dead:]
    pix = ev.y.astype(np.int64) * width + ev.x
    alive = ~np.isin(pix, dead)
    t, x, y, p = ev.t[alive], ev.x[alive], ev.y[alive], ev.p[alive]
    if len(hot) and hot_rate_hz > 0:
        counts = rng.poisson(hot_rate_hz * (t_end_us - t_start_us) * 1e-6, size=len(hot))
        hot_pix = np.repeat(hot, counts)
        hot_pol = np.repeat(rng.integers(0, 2, size=len(hot)), counts)
        hot_t = rng.integers(t_start_us, t_end_us + 1, size=len(hot_pix))
        t = np.concatenate([t, hot_t])
        x = np.concatenate([x, hot_pix % width])
        y = np.concatenate([y, hot_pix // width])
        p = np.concatenate([p, hot_pol])
    return _sorted(t, x, y, p)


def apply_event_noise(
    events: EventChunk,
    config: EventNoiseConfig,
    height: int,
    width: int,
    rng: np.random.Generator,
    t_start_us: int,
    t_end_us: int,
) -> EventChunk:
    """Contrast fluctuation, then defective pixels, then timestamp quantisation.

    Args:
        events: time-sorted events of one window ``[t_start_us, t_end_us]``.
        config: which noises and how strong.
        height, width: sensor size.
        rng: the random source (one per sample for reproducible augmentation).
        t_start_us, t_end_us: the window; hot-pixel events are drawn inside it.
    """
    if not isinstance(config, EventNoiseConfig):
        raise TypeError(f"config must be an EventNoiseConfig, got {type(config).__name__}")
    ev = contrast_fluctuation(events, height, width, config.contrast_fluctuation, rng)
    ev = defective_pixels(
        ev,
        height,
        width,
        rng,
        dead_fraction=config.dead_pixel_fraction,
        hot_fraction=config.hot_pixel_fraction,
        hot_rate_hz=config.hot_pixel_rate_hz,
        t_start_us=t_start_us,
        t_end_us=t_end_us,
    )
    return quantize_timestamps(ev, config.timestamp_quantum_us)
