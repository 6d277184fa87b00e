"""The sample event recording that ships with neurofeat, and the command that makes it.

``neurofeat energy`` and the other commands run on it when no ``--events`` is given. It is
simulated, not recorded: :func:`neurofeat.data.simulate` renders a piecewise-planar scene
textured with photographs that scikit-image ships (``camera``, ``astronaut``, ``coffee``,
``brick``, ``gravel``, ...; see :func:`neurofeat.data.make_scene`) in front of a far sky plane,
seen by a 480x640 camera moving on a smooth 6-DoF trajectory, and turns the log-intensity
threshold crossings into events (DVS noise model included). Reproduce it with::

    python -m neurofeat.input.sample neurofeat/assets/sample_events.npz

which prints the event count and the file size; the same seed gives the same events.
"""

from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from neurofeat.input.recording import Recording, load_recording, write_npz_recording

if TYPE_CHECKING:
    from neurofeat.data import SimulatorConfig

__all__ = ["load_sample", "make_sample", "sample_config", "sample_path"]

SAMPLE_NAME = "sample_events.npz"


def sample_config() -> SimulatorConfig:
    """The simulator settings of the shipped sample."""
    from neurofeat.data import EventModelConfig, SimulatorConfig

    return SimulatorConfig(
        width=640,
        height=480,
        duration_s=0.2,
        render_rate_hz=1000.0,
        frame_rate_hz=20.0,
        seed=7,
        events=EventModelConfig(threshold_pos=0.35, threshold_neg=0.35),
        with_depth=False,
    )


def sample_path() -> Path:
    """Where the shipped sample lies inside the installed package."""
    return Path(str(resources.files("neurofeat") / "assets" / SAMPLE_NAME))


def load_sample() -> Recording:
    """The shipped sample recording (480x640, 0.2 s, simulated; see the module docstring)."""
    path = sample_path()
    if not path.is_file():
        raise FileNotFoundError(
            f"the sample recording {path} is missing from this installation; regenerate it with "
            f"`python -m neurofeat.input.sample {path}`"
        )
    rec = load_recording(path)
    return Recording(rec.events, rec.height, rec.width, "the shipped sample recording")


def make_sample(path: str | Path) -> Recording:
    """Simulate the sample recording and write it to ``path`` (atomically)."""
    from neurofeat.data import simulate

    config = sample_config()
    seq = simulate(config)
    write_npz_recording(path, seq.events, config.height, config.width)
    return Recording(seq.events, config.height, config.width, str(path))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    usage = "usage: python -m neurofeat.input.sample OUT.npz"
    if len(argv) == 1 and argv[0] in ("-h", "--help"):
        print(usage)
        return 0
    if len(argv) != 1 or argv[0].startswith("-"):
        print(usage, file=sys.stderr)
        return 2
    rec = make_sample(argv[0])
    size = Path(argv[0]).stat().st_size
    t0, t1 = rec.t_range_us
    print(
        f"wrote {argv[0]}: {len(rec.events):,} events, {rec.height}x{rec.width}, "
        f"{(t1 - t0) / 1e6:.3f} s, {size / 1e6:.2f} MB"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
