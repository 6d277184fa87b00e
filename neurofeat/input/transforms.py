"""A Tonic-style transform: events in, the MCTS surface out, inside ``tonic.transforms.Compose``.

Tonic, the field's event-data library, passes a sample's events as a NumPy structured array with
fields ``x``, ``y``, ``t``, ``p`` and describes the sensor as ``sensor_size = (W, H, P)``: width
first. Everything in neurofeat is height first (tensors ``[C, H, W]``, ``sensor_hw``); this is the
one place the two meet, and :class:`ToMCTS` takes Tonic's ``(W, H, P)`` as Tonic's own transforms
(``ToFrame``) do and returns ``[10, H, W]``. Tonic's timestamps are microseconds (``t`` of its
datasets' ``dtype``); ``time_unit`` says so and can be changed for files in seconds.

    import tonic
    from neurofeat.input.transforms import ToMCTS

    transform = tonic.transforms.Compose([
        tonic.transforms.Denoise(filter_time=10_000),
        ToMCTS(sensor_size=tonic.datasets.DVSGesture.sensor_size),
    ])
    surface = transform(events)  # float32 [10, 128, 128], the surface at the last event

No import of ``tonic`` is needed here: the transform is a plain callable, which is all ``Compose``
asks of one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from neurofeat.input.mcts import DEFAULT_WINDOWS_MS, mcts, sensor_hw, structured_fields
from neurofeat.input.validation import TimeUnit

__all__ = ["ToMCTS"]


@dataclass(frozen=True)
class ToMCTS:
    """Events -> the MCTS surface ``[2K, H, W]`` float32 (:func:`neurofeat.input.mcts.mcts`).

    Attributes:
        sensor_size: Tonic's ``(width, height, polarities)``.
        time_unit: unit of the ``t`` field, ``"us"`` (Tonic's) or ``"s"``.
        t_ref: time the surface is taken at (same unit); default: the sample's last event.
        windows_ms: decay windows, default ``(1, 3, 10, 30, 100)`` ms.
        resolution: ``(height, width)`` multiples of 40 to centre-crop the surface to, as the
            networks need; default: the sensor's size, uncropped.
    """

    sensor_size: Sequence[int]
    time_unit: TimeUnit = "us"
    t_ref: int | float | None = None
    windows_ms: Sequence[float] = DEFAULT_WINDOWS_MS
    resolution: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        sensor_hw(None, None, self.sensor_size)  # Tonic's (W, H, P), checked once
        if self.resolution is not None:
            from neurofeat.input.sizes import check_size

            check_size(*self.resolution, what="ToMCTS resolution")
            h, w = sensor_hw(None, None, self.sensor_size)
            if self.resolution[0] > h or self.resolution[1] > w:
                raise ValueError(
                    f"ToMCTS resolution {self.resolution[0]}x{self.resolution[1]} is larger "
                    f"than the {h}x{w} sensor (sensor_size {tuple(self.sensor_size)})"
                )

    def __call__(self, events: Any) -> np.ndarray:
        if structured_fields(events) is None:
            raise TypeError(
                "ToMCTS takes a structured event array with fields x, y, t, p (Tonic's "
                f"events), got {type(events).__name__}"
            )
        surface = mcts(
            events,
            sensor_size=self.sensor_size,
            time_unit=self.time_unit,
            t_ref=self.t_ref,
            windows_ms=self.windows_ms,
        )
        if self.resolution is None:
            return surface
        from neurofeat.input.crop import center_crop

        return center_crop(surface, self.resolution)
