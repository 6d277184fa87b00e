"""The simulator's world: photograph textures, textured planes, the scene, and the camera's smooth
6-DoF trajectory (:mod:`neurofeat.data.simulator` renders events from them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "BOARD_TEXTURES",
    "Scene",
    "SmoothTrajectory",
    "TexturedPlane",
    "TrajectoryConfig",
    "load_texture",
    "make_scene",
]

#: Photographs (scikit-image) used for the boards: corner- and edge-rich.
BOARD_TEXTURES = ("camera", "astronaut", "coffee", "chelsea", "rocket", "coins", "clock", "page")
#: Repetitive textures for the large surfaces (tiled).
SURFACE_TEXTURES = ("brick", "gravel", "grass")
#: Texture resolution relative to the image's at a surface's nominal distance.
TEXELS_PER_PIXEL = 0.7


def load_texture(name: str) -> np.ndarray:
    """A scikit-image sample photograph as ``[H, W]`` float32 grayscale in ``[0, 1]``."""
    try:
        import skimage.data
        from skimage.color import rgb2gray, rgba2rgb
    except ImportError as err:  # scikit-image is an optional dependency
        raise ImportError(
            "the simulator textures its scene with scikit-image's sample images: "
            "pip install scikit-image"
        ) from err
    loader = getattr(skimage.data, name, None)
    if loader is None or not callable(loader):
        raise ValueError(f"texture {name!r} is not an image of skimage.data")
    image = np.asarray(loader())
    if image.dtype == bool or image.ndim not in (2, 3):
        raise ValueError(f"texture {name!r} is not a grayscale or colour photograph")
    if image.ndim == 3:
        if image.shape[2] == 4:
            image = rgba2rgb(image)
        image = rgb2gray(image)
    image = image.astype(np.float32)
    if image.max() > 1.0:
        image = image / 255.0
    return np.clip(image, 0.0, 1.0)


# ----- scene ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TexturedPlane:
    """A textured rectangle in the world.

    Attributes:
        name: label for diagnostics.
        center: rectangle centre in world coordinates, metres.
        u_axis, v_axis: orthonormal in-plane directions of the texture's columns and rows.
        half_width, half_height: half extents along ``u_axis`` / ``v_axis``, metres.
        texture: ``[Ht, Wt]`` float32 grayscale in ``[0, 1]``.
        tile_m: if set, the texture repeats every ``tile_m`` metres (along ``u``; ``v`` keeps the
            texture's aspect ratio) instead of stretching over the rectangle.
        is_sky: pixels where this plane is nearest count as sky (geometrically unreliable).
    """

    name: str
    center: tuple[float, float, float]
    u_axis: tuple[float, float, float]
    v_axis: tuple[float, float, float]
    half_width: float
    half_height: float
    texture: np.ndarray = field(repr=False)
    tile_m: float | None = None
    is_sky: bool = False

    def __post_init__(self) -> None:
        u, v = np.asarray(self.u_axis, float), np.asarray(self.v_axis, float)
        if abs(np.linalg.norm(u) - 1) > 1e-6 or abs(np.linalg.norm(v) - 1) > 1e-6:
            raise ValueError(f"plane {self.name!r}: u_axis and v_axis must be unit vectors")
        if abs(float(u @ v)) > 1e-6:
            raise ValueError(f"plane {self.name!r}: u_axis and v_axis must be orthogonal")
        if self.half_width <= 0 or self.half_height <= 0:
            raise ValueError(f"plane {self.name!r}: half extents must be positive")
        if self.texture.ndim != 2 or self.texture.dtype != np.float32:
            raise ValueError(f"plane {self.name!r}: texture must be [H, W] float32")
        if self.tile_m is not None and self.tile_m <= 0:
            raise ValueError(f"plane {self.name!r}: tile_m must be positive, got {self.tile_m}")

    @property
    def normal(self) -> np.ndarray:
        """Unit normal ``u × v`` (either side is rendered)."""
        return np.cross(np.asarray(self.u_axis, float), np.asarray(self.v_axis, float))


@dataclass(frozen=True)
class Scene:
    """The planes of a scene; exactly one or more of them may be sky."""

    planes: tuple[TexturedPlane, ...]

    def __post_init__(self) -> None:
        if not self.planes:
            raise ValueError("Scene needs at least one plane")


def _rotation_yaw_pitch(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    return Rotation.from_euler("yx", [yaw_deg, pitch_deg], degrees=True).as_matrix()


def _fit_texture(texture: np.ndarray, texels_per_m: float, extent_m: float) -> np.ndarray:
    """Resize so the texture has about ``texels_per_m`` over ``extent_m`` (prefiltered with
    INTER_AREA: a crude mip level that keeps aliasing, hence spurious events, down)."""
    width = int(np.clip(round(texels_per_m * extent_m), 8, texture.shape[1]))
    height = max(8, int(round(width * texture.shape[0] / texture.shape[1])))
    return cv2.resize(texture, (width, height), interpolation=cv2.INTER_AREA)


def _plain(rng: np.random.Generator) -> np.ndarray:
    """A texture of one grey in ``[0.25, 0.6]``: no event where it fills the view."""
    return np.full((8, 8), rng.uniform(0.25, 0.6), dtype=np.float32)


def _sky_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Smooth sky: a vertical gradient plus heavily blurred noise ("clouds"), in ``[0.55, 0.9]``."""
    noise = rng.standard_normal((16, 16)).astype(np.float32)
    clouds = cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
    clouds = cv2.GaussianBlur(clouds, (0, 0), sigmaX=size / 16)
    clouds = (clouds - clouds.min()) / max(float(np.ptp(clouds)), 1e-6)
    gradient = np.linspace(0.85, 0.65, size, dtype=np.float32)[:, None]
    return np.clip(gradient + 0.08 * (clouds - 0.5), 0.0, 1.0).astype(np.float32)


def make_scene(
    seed: int = 0,
    *,
    num_boards: int = 3,
    num_buildings: int = 3,
    focal_px: float = 200.0,
    sparse: bool = False,
) -> Scene:
    """A random outdoor-like scene in the world frame of a camera at the origin looking along +z
    (``y`` down).

    Layout: ``num_boards`` photo boards 2–4.5 m away, tilted up to ±30°; ``num_buildings``
    fronto-parallel facades 7–9 m away whose tops (random heights) form a skyline; a floor 1.4 m
    below the camera; a sky plane 1 km away covering the upper third of the view. ``focal_px``
    sets the texture resolution: about ``TEXELS_PER_PIXEL`` texels per image pixel at each
    surface's nominal distance, so textures are slightly magnified (bilinear, smooth) rather than
    minified (aliasing flicker would fire spurious events everywhere).

    ``sparse=True`` makes a scene like the shared real recordings, where most pixels see no
    event: the facades and the floor are plain (one grey each: a moving camera sees them change
    only at their outlines) and one or two boards (drawn) carry a photo, so
    events come from a few textured boards, the skyline and the sensor's noise (measured:
    ``benchmarks/README.md``, "Sparse simulated scenes").
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1]))
    if sparse:
        num_boards = min(num_boards, int(rng.integers(1, 3)))
    planes: list[TexturedPlane] = []
    board_names = rng.choice(
        BOARD_TEXTURES, size=num_boards, replace=num_boards > len(BOARD_TEXTURES)
    )
    for k, name in enumerate(board_names):
        z = rng.uniform(2.0, 4.5)
        x = (k - (num_boards - 1) / 2) * 1.3 + rng.uniform(-0.3, 0.3)
        y = rng.uniform(-0.2, 0.6)
        half_w = rng.uniform(0.4, 0.7)
        tex = load_texture(str(name))
        tex = _fit_texture(tex, focal_px / z, 2 * half_w)
        half_h = half_w * tex.shape[0] / tex.shape[1]
        rot = _rotation_yaw_pitch(rng.uniform(-30, 30), rng.uniform(-20, 20))
        planes.append(
            TexturedPlane(
                f"board_{name}", (x, y, z), tuple(rot[:, 0]), tuple(rot[:, 1]), half_w, half_h, tex
            )
        )
    span = 16.0
    edges = np.linspace(-span / 2, span / 2, num_buildings + 1)
    for k in range(num_buildings):
        name = SURFACE_TEXTURES[int(rng.integers(len(SURFACE_TEXTURES)))]
        z = rng.uniform(7.0, 9.0)
        top = rng.uniform(-1.6, -0.6)
        bottom = 3.0
        tile = 3.0
        tex = _fit_texture(load_texture(name), TEXELS_PER_PIXEL * focal_px / z, tile)
        if sparse:
            tex = _plain(rng)
        planes.append(
            TexturedPlane(
                f"building_{k}_{name}",
                ((edges[k] + edges[k + 1]) / 2, (top + bottom) / 2, z),
                (1.0, 0.0, 0.0),
                (0.0, 1.0, 0.0),
                (edges[k + 1] - edges[k]) / 2,
                (bottom - top) / 2,
                tex,
                tile_m=tile,
            )
        )
    floor_tex = _fit_texture(load_texture("grass"), TEXELS_PER_PIXEL * focal_px / 6.0, 3.0)
    if sparse:
        floor_tex = _plain(rng)
    planes.append(
        TexturedPlane(
            "floor", (0.0, 1.4, 5.3), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0), 10.0, 5.0, floor_tex, 3.0
        )
    )
    planes.append(
        TexturedPlane(
            "sky",
            (0.0, -400.0, 1000.0),
            (1.0, 0.0, 0.0),
            (0.0, 1.0, 0.0),
            3000.0,
            1600.0,
            _sky_texture(rng),
            is_sky=True,
        )
    )
    return Scene(tuple(planes))


# ----- trajectory -------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrajectoryConfig:
    """A smooth 6-DoF trajectory: per axis, a sum of ``num_harmonics`` sinusoids.

    Attributes:
        translation_amplitude_m: ``(x, y, z)`` amplitude of each sinusoid, metres.
        rotation_amplitude_deg: ``(x, y, z)`` amplitude of the rotation vector, degrees.
        frequency_range_hz: frequencies are drawn uniformly in this range.
        num_harmonics: sinusoids per axis.
    """

    translation_amplitude_m: tuple[float, float, float] = (0.15, 0.08, 0.12)
    rotation_amplitude_deg: tuple[float, float, float] = (6.0, 9.0, 4.0)
    frequency_range_hz: tuple[float, float] = (0.4, 1.2)
    num_harmonics: int = 2

    def __post_init__(self) -> None:
        lo, hi = self.frequency_range_hz
        if not 0 < lo <= hi:
            raise ValueError(
                f"TrajectoryConfig.frequency_range_hz must satisfy 0 < low <= high, got {lo, hi}"
            )
        if self.num_harmonics < 1:
            raise ValueError(
                f"TrajectoryConfig.num_harmonics must be >= 1, got {self.num_harmonics}"
            )
        if any(a < 0 for a in self.translation_amplitude_m + self.rotation_amplitude_deg):
            raise ValueError("TrajectoryConfig amplitudes must be non-negative")


class SmoothTrajectory:
    """Camera-to-world pose as a function of time (seconds):
    ``t_wc(t) = Σ_h A_h ⊙ (sin(2π f_h t + φ_h) - sin φ_h)``, ``R_wc(t) = exp([r(t)]_×)`` with
    ``r(t)`` built the same way; the camera starts at the origin with ``R = I``."""

    def __init__(self, config: TrajectoryConfig, rng: np.random.Generator) -> None:
        h = config.num_harmonics
        lo, hi = config.frequency_range_hz
        self.freq = rng.uniform(lo, hi, size=(2, h, 3))
        self.phase = rng.uniform(0, 2 * np.pi, size=(2, h, 3))
        scale = rng.uniform(0.5, 1.0, size=(2, h, 3)) / h
        self.amp = np.stack(
            [
                scale[0] * np.asarray(config.translation_amplitude_m),
                scale[1] * np.deg2rad(np.asarray(config.rotation_amplitude_deg)),
            ]
        )

    def _curve(self, k: int, t_s: np.ndarray) -> np.ndarray:
        arg = 2 * np.pi * self.freq[k][None] * t_s[:, None, None] + self.phase[k][None]
        return np.sum(self.amp[k][None] * (np.sin(arg) - np.sin(self.phase[k][None])), axis=1)

    def poses(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(R_wc [N, 3, 3], t_wc [N, 3])`` at times ``t_s`` [N] seconds."""
        t_s = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        position = self._curve(0, t_s)
        rotation = Rotation.from_rotvec(self._curve(1, t_s)).as_matrix()
        return rotation, position
