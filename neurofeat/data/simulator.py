"""An event-camera simulator over a textured piecewise-planar 3-D scene.

The scene is a set of rectangles in 3-D ("boards", "buildings", a floor) textured with real
photographs that scikit-image ships (``skimage.data.camera()``, ``astronaut()``, ``coffee()``,
``brick()``, ``gravel()``, …, converted to grayscale), in front of a far "sky" plane with a smooth
texture. A camera moves along a smooth 6-DoF trajectory (sums of sinusoids in position and in the
rotation vector). Each render casts one ray per pixel, intersects it with every plane and keeps the
nearest hit (``cv2.remap`` samples the winning texture). Events follow the DVS model:

.. math::

    L(\\mathbf{u}, t) = \\log\\big(I(\\mathbf{u}, t) + \\epsilon\\big), \\qquad
    \\text{event } (\\mathbf{u}, t_k, p) \\text{ when }
    |L(\\mathbf{u}, t_k) - L_\\text{ref}(\\mathbf{u})| \\ge C_p(\\mathbf{u}),

after which the per-pixel reference moves by one threshold, ``L_ref += ±C``. Between two renders
``L`` is interpolated linearly in time, so a pixel crossing several thresholds emits several events
at the interpolated crossing times. Non-idealities: per-pixel threshold mismatch (fixed for the
sequence) and per-event threshold noise, a refractory period (crossings closer than it to the
pixel's previous event are dropped, the reference still moves), hot pixels (Poisson events at a
high rate), background shot noise, and Gaussian timestamp jitter.

Everything is seeded: the same :class:`SimulatorConfig` gives bit-identical output. Independent
random streams (scene, trajectory, thresholds, crossings, noise) are spawned from the seed, so
changing one noise setting does not reshuffle the others.

Outputs (:class:`SimulatedSequence`): events (int64 µs, see :mod:`neurofeat.data.events`),
grayscale frames with timestamps, camera-to-world poses (``qx qy qz qw``), intrinsics, the sky mask
of every frame and optionally its depth. :func:`~neurofeat.data.ecd.write_ecd_sequence` writes the
ECD layout (plus ``sky_masks/`` and ``depth/``) that :class:`~neurofeat.data.ECDSequence` reads.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from .events import EventChunk
from .scene import (
    Scene,
    SmoothTrajectory,
    TexturedPlane,
    TrajectoryConfig,
    load_texture,
    make_scene,
)
from .sequence import CameraIntrinsics, PoseTrajectory

__all__ = [
    "EventGenerator",
    "EventModelConfig",
    "Scene",
    "SimulatedSequence",
    "SimulatorConfig",
    "SmoothTrajectory",
    "TexturedPlane",
    "TrajectoryConfig",
    "load_texture",
    "make_scene",
    "simulate",
]


# ----- event model ------------------------------------------------------------------------------
@dataclass(frozen=True)
class EventModelConfig:
    """DVS pixel model.

    Attributes:
        threshold_pos, threshold_neg: nominal contrast thresholds ``C`` (log-intensity units).
        threshold_sigma_pixel: relative std of the fixed per-pixel threshold mismatch.
        threshold_sigma_event: relative std of the threshold redrawn after every event.
        refractory_us: minimum time between two events of a pixel.
        hot_pixel_fraction: fraction of pixels that fire at ``hot_pixel_rate_hz``.
        hot_pixel_rate_hz: event rate of a hot pixel (one polarity per hot pixel).
        shot_noise_rate_hz: background noise events per pixel per second (random polarity).
        timestamp_jitter_us: std of the Gaussian jitter added to every timestamp.
        log_eps: offset in ``log(I + log_eps)``, intensities in ``[0, 1]``.
    """

    threshold_pos: float = 0.2
    threshold_neg: float = 0.2
    threshold_sigma_pixel: float = 0.03
    threshold_sigma_event: float = 0.02
    refractory_us: float = 100.0
    hot_pixel_fraction: float = 1e-4
    hot_pixel_rate_hz: float = 100.0
    shot_noise_rate_hz: float = 0.1
    timestamp_jitter_us: float = 10.0
    log_eps: float = 0.02

    def __post_init__(self) -> None:
        for name in ("threshold_pos", "threshold_neg", "log_eps"):
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"EventModelConfig.{name} must be positive, got {getattr(self, name)}"
                )
        for name in (
            "threshold_sigma_pixel",
            "threshold_sigma_event",
            "refractory_us",
            "hot_pixel_rate_hz",
            "shot_noise_rate_hz",
            "timestamp_jitter_us",
        ):
            if not getattr(self, name) >= 0:
                raise ValueError(
                    f"EventModelConfig.{name} must be non-negative, got {getattr(self, name)}"
                )
        if not 0 <= self.hot_pixel_fraction <= 1:
            raise ValueError(
                "EventModelConfig.hot_pixel_fraction must be in [0, 1], "
                f"got {self.hot_pixel_fraction}"
            )

    @classmethod
    def ideal(cls) -> EventModelConfig:
        """No noise at all: exact thresholds, no refractory period, no hot pixels, no jitter."""
        return cls(
            threshold_sigma_pixel=0.0,
            threshold_sigma_event=0.0,
            refractory_us=0.0,
            hot_pixel_fraction=0.0,
            shot_noise_rate_hz=0.0,
            timestamp_jitter_us=0.0,
        )


@dataclass(frozen=True)
class SimulatorConfig:
    """Everything :func:`simulate` needs; the same config gives bit-identical output.

    Attributes:
        width, height: sensor size in pixels (ECD: 240 × 180).
        focal_px: focal length ``fx = fy`` in pixels (``None``: ``0.83·width``, ECD-like).
        duration_s: sequence length in seconds.
        render_rate_hz: rate of the internal renders between which log intensity is interpolated.
        frame_rate_hz: rate of the grayscale frames that are output.
        pose_rate_hz: rate of the ground-truth poses that are output.
        seed: master seed.
        scene_seed: seed of :func:`make_scene` (``None``: ``seed``).
        trajectory, events: see :class:`TrajectoryConfig`, :class:`EventModelConfig`.
        with_depth: also output each frame's depth map.
        sparse: a sparse scene (:func:`make_scene`'s ``sparse``): plain facades and floor, at
            most two textured boards, so most pixels see only noise, as on real recordings.
    """

    width: int = 240
    height: int = 180
    focal_px: float | None = None
    duration_s: float = 0.5
    render_rate_hz: float = 1000.0
    frame_rate_hz: float = 25.0
    pose_rate_hz: float = 200.0
    seed: int = 0
    scene_seed: int | None = None
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    events: EventModelConfig = field(default_factory=EventModelConfig)
    with_depth: bool = True
    sparse: bool = False

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 8:
                raise ValueError(f"SimulatorConfig.{name} must be an integer >= 8, got {value!r}")
        for name in ("duration_s", "render_rate_hz", "frame_rate_hz", "pose_rate_hz"):
            if not getattr(self, name) > 0:
                raise ValueError(
                    f"SimulatorConfig.{name} must be positive, got {getattr(self, name)}"
                )
        if self.focal_px is not None and not self.focal_px > 0:
            raise ValueError(f"SimulatorConfig.focal_px must be positive, got {self.focal_px}")
        if self.render_rate_hz < self.frame_rate_hz:
            raise ValueError(
                f"SimulatorConfig.render_rate_hz ({self.render_rate_hz}) must be at least "
                f"frame_rate_hz ({self.frame_rate_hz})"
            )

    @property
    def intrinsics(self) -> CameraIntrinsics:
        f = 0.83 * self.width if self.focal_px is None else float(self.focal_px)
        return CameraIntrinsics(
            f, f, (self.width - 1) / 2, (self.height - 1) / 2, self.width, self.height
        )


@dataclass(frozen=True)
class SimulatedSequence:
    """Output of :func:`simulate`.

    Attributes:
        events: all events, time-sorted, canonical form.
        frames: ``[F, H, W]`` uint8 grayscale frames.
        frame_t_us: ``[F]`` int64 frame timestamps.
        frame_poses: camera-to-world pose at each frame time.
        sky_masks: ``[F, H, W]`` bool, True where the pixel sees the sky.
        depths: ``[F, H, W]`` float32 z-depth in metres (sky: the sky plane's depth), or None.
        poses: ground-truth trajectory at ``pose_rate_hz``.
        intrinsics: the pinhole camera (no distortion).
        config: the configuration that produced it.
    """

    events: EventChunk
    frames: np.ndarray
    frame_t_us: np.ndarray
    frame_poses: PoseTrajectory
    sky_masks: np.ndarray
    depths: np.ndarray | None
    poses: PoseTrajectory
    intrinsics: CameraIntrinsics
    config: SimulatorConfig


_REMAP_COLUMNS = 4096  # cv2.remap refuses maps with a side of SHRT_MAX (32767) or more


def _sample_texture(
    texture: np.ndarray, map_x: np.ndarray, map_y: np.ndarray, border: int
) -> np.ndarray:
    """Bilinear texture samples at ``N`` points, ``[N]`` float32.

    The points are laid out as a ``[rows, 4096]`` map (padded), since ``cv2.remap`` limits both
    map sides to below 32767: a single-row map fails at 480x640 (307,200 pixels).
    """
    n = map_x.size
    rows = -(-n // _REMAP_COLUMNS)
    padded = rows * _REMAP_COLUMNS
    mx = np.zeros(padded, dtype=np.float32)
    my = np.zeros(padded, dtype=np.float32)
    mx[:n], my[:n] = map_x, map_y
    sampled = cv2.remap(
        texture,
        mx.reshape(rows, _REMAP_COLUMNS),
        my.reshape(rows, _REMAP_COLUMNS),
        interpolation=cv2.INTER_LINEAR,
        borderMode=border,
    )
    return sampled.ravel()[:n]


class _Renderer:
    """Ray casting against the scene's planes; precomputes the per-pixel rays once.

    A plane entirely in front of the camera is only tested inside the bounding box of its
    projected corners, which keeps small boards cheap. Sky planes are assumed to lie behind every
    other plane and are tested last, on the rays that hit nothing else.
    """

    def __init__(self, scene: Scene, intrinsics: CameraIntrinsics) -> None:
        self.scene = scene
        self.intrinsics = intrinsics
        self.shape = (intrinsics.height, intrinsics.width)
        cols = np.arange(intrinsics.width, dtype=np.float32)
        rows = np.arange(intrinsics.height, dtype=np.float32)
        # Normalised ray directions d_c = (X, Y, 1): the z-depth of a hit is the ray parameter.
        self.ray_x = np.broadcast_to(((cols - intrinsics.cx) / intrinsics.fx)[None, :], self.shape)
        self.ray_y = np.broadcast_to(((rows - intrinsics.cy) / intrinsics.fy)[:, None], self.shape)
        self.sky_ids = np.array([p.is_sky for p in scene.planes])
        self.geometry = []
        for plane in scene.planes:
            center = np.asarray(plane.center, dtype=np.float64)
            u, v = np.asarray(plane.u_axis, np.float64), np.asarray(plane.v_axis, np.float64)
            corners = np.array(
                [center + su * plane.half_width * u + sv * plane.half_height * v
                 for su in (-1, 1) for sv in (-1, 1)]
            )  # fmt: skip
            self.geometry.append((center, plane.normal, u, v, corners))

    def _bbox(self, corners_w: np.ndarray, r_wc: np.ndarray, t_wc: np.ndarray) -> tuple:
        """Pixel box ``(r0, r1, c0, c1)`` holding the plane, or the whole image."""
        h, w = self.shape
        corners_c = (corners_w - t_wc) @ r_wc
        if np.any(corners_c[:, 2] < 0.05):
            return 0, h, 0, w
        k = self.intrinsics
        cols = k.fx * corners_c[:, 0] / corners_c[:, 2] + k.cx
        rows = k.fy * corners_c[:, 1] / corners_c[:, 2] + k.cy
        c0, c1 = int(np.floor(cols.min())) - 1, int(np.ceil(cols.max())) + 2
        r0, r1 = int(np.floor(rows.min())) - 1, int(np.ceil(rows.max())) + 2
        return max(r0, 0), min(r1, h), max(c0, 0), min(c1, w)

    def _intersect(self, k, plane, r_wc, t_wc, idx, depth, plane_id, coord_a, coord_b) -> None:
        """Ray-plane test for the flat pixel indices ``idx`` (used for sky planes)."""
        center, n_w, u_w, v_w, _ = self.geometry[k]
        X, Y = self.ray_x.ravel()[idx], self.ray_y.ravel()[idx]
        n_c, u_c, v_c = r_wc.T @ n_w, r_wc.T @ u_w, r_wc.T @ v_w
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            s = np.float32(n_w @ (center - t_wc)) / (n_c[0] * X + n_c[1] * Y + n_c[2])
        offset = t_wc - center
        a = float(u_w @ offset) + s * (u_c[0] * X + u_c[1] * Y + u_c[2])
        b = float(v_w @ offset) + s * (v_c[0] * X + v_c[1] * Y + v_c[2])
        with np.errstate(invalid="ignore"):
            hit = (s > 1e-3) & (np.abs(a) <= plane.half_width) & (np.abs(b) <= plane.half_height)
        sel = idx[hit]
        depth.ravel()[sel] = s[hit]
        plane_id.ravel()[sel] = k
        coord_a.ravel()[sel] = a[hit]
        coord_b.ravel()[sel] = b[hit]

    def render(
        self, r_wc: np.ndarray, t_wc: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(intensity [H, W] float32 in [0, 1], depth [H, W] float32, plane_id [H, W] int)``."""
        depth = np.full(self.shape, np.inf, dtype=np.float32)
        plane_id = np.full(self.shape, -1, dtype=np.int64)
        coord_a = np.zeros(self.shape, dtype=np.float32)
        coord_b = np.zeros(self.shape, dtype=np.float32)
        order = sorted(range(len(self.scene.planes)), key=lambda i: self.scene.planes[i].is_sky)
        for k in order:
            plane = self.scene.planes[k]
            center, n_w, u_w, v_w, corners = self.geometry[k]
            if plane.is_sky:
                # Sky planes lie behind everything: only test the rays nothing else has hit.
                miss = np.flatnonzero(plane_id.ravel() < 0)
                if miss.size == 0:
                    continue
                self._intersect(k, plane, r_wc, t_wc, miss, depth, plane_id, coord_a, coord_b)
                continue
            r0, r1, c0, c1 = self._bbox(corners, r_wc, t_wc)
            if r1 <= r0 or c1 <= c0:
                continue
            X, Y = self.ray_x[r0:r1, c0:c1], self.ray_y[r0:r1, c0:c1]
            # Directions in the camera frame: a·d_w = (R_wcᵀ a)·d_c.
            n_c, u_c, v_c = r_wc.T @ n_w, r_wc.T @ u_w, r_wc.T @ v_w
            denom = np.float32(n_c[0]) * X + np.float32(n_c[1]) * Y + np.float32(n_c[2])
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                s = np.float32(n_w @ (center - t_wc)) / denom
            offset = t_wc - center
            a = np.float32(u_w @ offset) + s * (
                np.float32(u_c[0]) * X + np.float32(u_c[1]) * Y + np.float32(u_c[2])
            )
            b = np.float32(v_w @ offset) + s * (
                np.float32(v_c[0]) * X + np.float32(v_c[1]) * Y + np.float32(v_c[2])
            )
            box_depth = depth[r0:r1, c0:c1]
            with np.errstate(invalid="ignore"):
                hit = (
                    (s > 1e-3)
                    & (s < box_depth)
                    & (np.abs(a) <= plane.half_width)
                    & (np.abs(b) <= plane.half_height)
                )
            box_depth[hit] = s[hit]
            plane_id[r0:r1, c0:c1][hit] = k
            coord_a[r0:r1, c0:c1][hit] = a[hit]
            coord_b[r0:r1, c0:c1][hit] = b[hit]
        intensity = np.zeros(self.shape, dtype=np.float32)
        flat_id, flat_a, flat_b = plane_id.ravel(), coord_a.ravel(), coord_b.ravel()
        flat_i = intensity.ravel()
        for k, plane in enumerate(self.scene.planes):
            idx = np.flatnonzero(flat_id == k)
            if idx.size == 0:
                continue
            tex = plane.texture
            th, tw = tex.shape
            if plane.tile_m is None:
                map_x = (flat_a[idx] / plane.half_width + 1) * (0.5 * (tw - 1))
                map_y = (flat_b[idx] / plane.half_height + 1) * (0.5 * (th - 1))
                border = cv2.BORDER_REPLICATE
            else:
                texels_per_m = tw / plane.tile_m
                map_x = (flat_a[idx] + plane.half_width) * texels_per_m
                map_y = (flat_b[idx] + plane.half_height) * texels_per_m
                border = cv2.BORDER_WRAP
            flat_i[idx] = _sample_texture(tex, map_x, map_y, border)
        missed = flat_id < 0
        if missed.any():  # rays that miss everything look at the (uniform) far sky
            sky = [p for p in self.scene.planes if p.is_sky]
            flat_i[missed] = float(sky[0].texture.mean()) if sky else 0.5
        return intensity, depth, plane_id

    def is_sky(self, plane_id: np.ndarray) -> np.ndarray:
        sky = np.zeros(plane_id.shape, dtype=bool)
        hit = plane_id >= 0
        sky[hit] = self.sky_ids[plane_id[hit]]
        sky[~hit] = True
        return sky


class EventGenerator:
    """DVS pixel array: per-pixel reference level, contrast thresholds and last event time.

    Call :meth:`step` with consecutive log-intensity samples; :meth:`collect` returns the events
    ``(t_us float [N], pixel index [N], polarity [N])`` in emission order (not time-sorted).

    Args:
        config: the pixel model.
        log_init: ``[P]`` (or any shape, flattened) initial log intensity = initial reference.
        rng: source of the threshold mismatch and the per-event threshold noise.
    """

    def __init__(
        self, config: EventModelConfig, log_init: np.ndarray, rng: np.random.Generator
    ) -> None:
        self.config = config
        self.rng = rng
        n = log_init.size
        mismatch = rng.standard_normal((2, n)) * config.threshold_sigma_pixel
        self.c_pixel = np.stack(
            [
                config.threshold_pos * np.clip(1 + mismatch[0], 0.1, None),
                config.threshold_neg * np.clip(1 + mismatch[1], 0.1, None),
            ]
        )
        self.c_now = self.c_pixel.copy()
        self.ref = log_init.astype(np.float64).ravel().copy()
        self.last_t = np.full(n, -np.inf)
        self.out_t: list[np.ndarray] = []
        self.out_i: list[np.ndarray] = []
        self.out_p: list[np.ndarray] = []

    def _redraw(self, polarity: int, idx: np.ndarray) -> None:
        sigma = self.config.threshold_sigma_event
        c = self.c_pixel[polarity, idx]
        if sigma > 0:
            c = c * np.clip(1 + sigma * self.rng.standard_normal(idx.size), 0.1, None)
        self.c_now[polarity, idx] = c

    def step(self, log0: np.ndarray, log1: np.ndarray, t0_us: float, t1_us: float) -> None:
        """Emit the crossings of the linear log-intensity ramp ``log0 → log1`` over [t0, t1].

        A pixel whose ramp passes ``L_ref + k·C`` for ``k = 1..n`` emits ``n`` events at the
        interpolated times ``t0 + (L_ref + k·C - log0) / (log1 - log0) · (t1 - t0)`` (``C`` is
        redrawn after every event when ``threshold_sigma_event > 0``).
        """
        dlog = log1 - log0
        refractory = self.config.refractory_us
        for polarity, sign in ((1, 1.0), (0, -1.0)):
            c_row = self.c_now[polarity]
            idx = np.flatnonzero(sign * (log1 - self.ref) >= c_row)
            while idx.size:
                level = self.ref[idx] + sign * c_row[idx]
                with np.errstate(divide="ignore", invalid="ignore"):
                    frac = np.where(dlog[idx] != 0, (level - log0[idx]) / dlog[idx], 0.0)
                tau = t0_us + np.clip(frac, 0.0, 1.0) * (t1_us - t0_us)
                fire = tau - self.last_t[idx] >= refractory
                fired = idx[fire]
                self.out_t.append(tau[fire])
                self.out_i.append(fired)
                self.out_p.append(np.full(fired.size, polarity, dtype=np.int8))
                self.last_t[fired] = tau[fire]
                self.ref[idx] = level
                self._redraw(polarity, idx)
                idx = idx[sign * (log1[idx] - self.ref[idx]) >= c_row[idx]]

    def collect(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.out_t:
            return np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int8)
        return np.concatenate(self.out_t), np.concatenate(self.out_i), np.concatenate(self.out_p)


def _noise_events(
    config: EventModelConfig, n_pix: int, duration_us: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hot-pixel and shot-noise events: ``(t_us float, pixel index, polarity)``."""
    parts_t, parts_i, parts_p = [], [], []
    n_hot = int(round(config.hot_pixel_fraction * n_pix))
    if n_hot and config.hot_pixel_rate_hz > 0:
        hot = rng.choice(n_pix, size=n_hot, replace=False)
        hot_pol = rng.integers(0, 2, size=n_hot).astype(np.int8)
        counts = rng.poisson(config.hot_pixel_rate_hz * duration_us * 1e-6, size=n_hot)
        parts_i.append(np.repeat(hot, counts))
        parts_p.append(np.repeat(hot_pol, counts))
        parts_t.append(rng.uniform(0, duration_us, size=int(counts.sum())))
    if config.shot_noise_rate_hz > 0:
        total = int(rng.poisson(config.shot_noise_rate_hz * n_pix * duration_us * 1e-6))
        parts_i.append(rng.integers(0, n_pix, size=total))
        parts_p.append(rng.integers(0, 2, size=total).astype(np.int8))
        parts_t.append(rng.uniform(0, duration_us, size=total))
    if not parts_t:
        return np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int8)
    return np.concatenate(parts_t), np.concatenate(parts_i), np.concatenate(parts_p)


def _pose_trajectory(traj: SmoothTrajectory, t_us: np.ndarray) -> PoseTrajectory:
    rot, pos = traj.poses(t_us * 1e-6)
    quat = Rotation.from_matrix(rot).as_quat()
    return PoseTrajectory(t_us.astype(np.int64), pos, quat)


def simulate(
    config: SimulatorConfig | None = None, scene: Scene | None = None
) -> SimulatedSequence:
    """Simulate one sequence (see the module docstring).

    Args:
        config: simulator settings (default :class:`SimulatorConfig()`).
        scene: the scene (default ``make_scene(config.scene_seed or config.seed)``).
    """
    config = SimulatorConfig() if config is None else config
    if not isinstance(config, SimulatorConfig):
        raise TypeError(f"config must be a SimulatorConfig, got {type(config).__name__}")
    intrinsics = config.intrinsics
    if scene is None:
        scene_seed = config.seed if config.scene_seed is None else config.scene_seed
        scene = make_scene(scene_seed, focal_px=intrinsics.fx, sparse=config.sparse)
    seeds = np.random.SeedSequence(int(config.seed)).spawn(4)
    rng_traj, rng_thresh, rng_noise, rng_jitter = (np.random.default_rng(s) for s in seeds)
    trajectory = SmoothTrajectory(config.trajectory, rng_traj)
    renderer = _Renderer(scene, intrinsics)
    ev = config.events
    duration_us = config.duration_s * 1e6

    # Renders on a uniform grid; events from the interpolated log intensity between them.
    n_steps = max(1, int(np.ceil(config.duration_s * config.render_rate_hz)))
    render_t_us = np.linspace(0.0, duration_us, n_steps + 1)
    rot, pos = trajectory.poses(render_t_us * 1e-6)
    intensity, _, _ = renderer.render(rot[0], pos[0])
    log_prev = np.log(intensity.ravel().astype(np.float64) + ev.log_eps)
    generator = EventGenerator(ev, log_prev, rng_thresh)
    for k in range(1, n_steps + 1):
        intensity, _, _ = renderer.render(rot[k], pos[k])
        log_next = np.log(intensity.ravel().astype(np.float64) + ev.log_eps)
        generator.step(log_prev, log_next, render_t_us[k - 1], render_t_us[k])
        log_prev = log_next

    t_ev, pix, pol = generator.collect()
    t_noise, pix_noise, pol_noise = _noise_events(
        ev, intrinsics.width * intrinsics.height, duration_us, rng_noise
    )
    t_ev = np.concatenate([t_ev, t_noise])
    pix = np.concatenate([pix, pix_noise])
    pol = np.concatenate([pol, pol_noise])
    if ev.timestamp_jitter_us > 0:
        t_ev = t_ev + rng_jitter.normal(0.0, ev.timestamp_jitter_us, size=t_ev.size)
    t_us = np.rint(np.clip(t_ev, 0.0, duration_us)).astype(np.int64)
    order = np.lexsort((pix, t_us))
    t_us, pix, pol = t_us[order], pix[order], pol[order]
    events = EventChunk.from_arrays(t_us, pix % intrinsics.width, pix // intrinsics.width, pol)

    # Frames and their labels, rendered at their own timestamps.
    n_frames = int(np.floor(config.duration_s * config.frame_rate_hz + 1e-9)) + 1
    frame_t_us = np.rint(np.arange(n_frames) * 1e6 / config.frame_rate_hz).astype(np.int64)
    frame_poses = _pose_trajectory(trajectory, frame_t_us)
    frames = np.zeros((n_frames, intrinsics.height, intrinsics.width), dtype=np.uint8)
    sky = np.zeros(frames.shape, dtype=bool)
    depths = np.zeros(frames.shape, dtype=np.float32) if config.with_depth else None
    f_rot, f_pos = trajectory.poses(frame_t_us * 1e-6)
    for i in range(n_frames):
        intensity, depth, plane_id = renderer.render(f_rot[i], f_pos[i])
        frames[i] = np.clip(np.rint(intensity * 255.0), 0, 255).astype(np.uint8)
        sky[i] = renderer.is_sky(plane_id)
        if depths is not None:
            depths[i] = depth

    n_poses = int(np.floor(config.duration_s * config.pose_rate_hz + 1e-9)) + 1
    pose_t_us = np.rint(np.arange(n_poses) * 1e6 / config.pose_rate_hz).astype(np.int64)
    return SimulatedSequence(
        events=events,
        frames=frames,
        frame_t_us=frame_t_us,
        frame_poses=frame_poses,
        sky_masks=sky,
        depths=depths,
        poses=_pose_trajectory(trajectory, pose_t_us),
        intrinsics=intrinsics,
        config=config,
    )
