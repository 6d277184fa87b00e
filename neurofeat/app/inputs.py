"""What a command reads: the recording (the sample, a file, or the windows of a camera file the
surfaces need), the network input size, and the one MCTS batch it profiles."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from neurofeat.app.options import UsageError, existing_path, since_start, size_hw

__all__ = [
    "COMPILE_HELP",
    "DEFAULT_HW",
    "RESOLUTION_HELP",
    "add_events_options",
    "event_stream",
    "open_events",
    "prepare_network",
    "profiled_input",
    "recording",
    "resolution",
]

DEFAULT_HW = (480, 640)
RESOLUTION_HELP = (
    "network input size HxW, multiples of 40 (default 480x640, or the largest centred crop "
    "that fits a smaller sensor)"
)

COMPILE_HELP = (
    "run the network compiled by torch.compile (neurofeat.models.optimize): the eager model's "
    "spike counts, faster forwards after a compile of minutes on the first one per input size "
    "(cached on disk for later runs)"
)

EVENTS_HELP = (
    "event recording: .npz, ECD folder/events.txt, EDS folder/events.h5, DSEC or TUM-VIE .h5, "
    "or a camera file: Prophesee .raw (EVT 2/2.1/3) or .dat, .aedat4, Event Stream .es, CSV "
    "(t,x,y,on)"
)


def add_events_options(p: argparse.ArgumentParser, *, positional: bool = False) -> None:
    if positional:
        p.add_argument("events", metavar="EVENTS", type=existing_path, help=EVENTS_HELP)
    else:
        p.add_argument(
            "--events",
            metavar="PATH",
            type=existing_path,
            help=EVENTS_HELP + " (default: the sample recording shipped with neurofeat)",
        )
    p.add_argument(
        "--sensor-size",
        type=size_hw,
        metavar="HxW",
        help="sensor height x width, for recordings that do not store it (CSV, ECD text, a "
        "Prophesee file of an unknown sensor; ECD default 180x240); a file that stores its "
        "size refuses a different one",
    )


def open_events(args: argparse.Namespace, path: str | None = None) -> Any:
    """``--events`` (or ``path``; the sample without either), opened: a recording in memory
    (:class:`neurofeat.input.Recording`: the sample, files read whole) or a source that streams
    from disk (a camera file, an ECD ``events.txt``, HDF5 / ``.npz`` windows)."""
    from neurofeat.data.camera import camera_format
    from neurofeat.input.recording import load_recording, open_windows
    from neurofeat.input.sample import load_sample

    path = path if path is not None else args.events
    if path is None:
        if args.sensor_size is not None:
            raise UsageError("--sensor-size needs --events (the sample stores its size)")
        return load_sample()
    if camera_format(path) is not None and Path(path).is_file():
        from neurofeat.data.camera import CameraFile

        return CameraFile(path, sensor_hw=args.sensor_size)
    ecd = _ecd_events(path, args.sensor_size)
    if ecd is not None:
        return ecd
    h5 = open_windows(path, args.sensor_size) if Path(path).exists() else None
    if h5 is not None:  # HDF5 (EDS, DSEC, TUM-VIE) or .npz: the windows, not the whole file
        return h5
    return load_recording(path, sensor_hw=args.sensor_size)


def recording(args: argparse.Namespace, path: str | None = None, source: Any = None) -> Any:
    """The recording the commands take their surfaces from: in memory as it is, or a streaming
    ``source`` (:func:`open_events`, opened here unless given) read as the windows the command
    needs (:func:`_windows`)."""
    from neurofeat.input.recording import Recording

    source = open_events(args, path) if source is None else source
    return source if isinstance(source, Recording) else _windows(args, source)


def _ecd_events(path: str, sensor_hw: tuple[int, int] | None) -> Any:
    """The ECD sequence of an ``events.txt`` or an ECD folder, else None."""
    from neurofeat.data import ECDSequence, detect_layout

    given = Path(path)
    if given.is_file() and given.name == "events.txt":
        folder = given.parent
    elif given.is_dir() and detect_layout(given, events_only=True) == "ecd":
        folder = given
    else:
        return None
    size = {} if sensor_hw is None else {"height": sensor_hw[0], "width": sensor_hw[1]}
    return ECDSequence(folder, **size)


def _windows(args: argparse.Namespace, camera: Any) -> Any:
    """A camera file or an ECD ``events.txt`` read as the surfaces of the command need it: one
    streaming pass for its time range, one for the 100 ms before each time the command takes a
    surface at (the last event, the calibration times, detect's two times), so memory holds
    those windows and one chunk, not the file."""
    from neurofeat.input.recording import load_windows, reference_times

    scan = camera.scan()
    t_first, t_last = scan.t_first_us, scan.t_last_us
    n = args.calibration_samples
    times = [t_last, *reference_times(t_first, t_last, n + 1)[:-1]]
    times += reference_times(t_first, t_last, 2)
    for name in ("t0", "t1"):
        seconds = getattr(args, name, None)
        if seconds is not None:
            t = t_first + int(round(seconds * 1e6))
            if t_first <= t <= t_last:
                times.append(t)
    return load_windows(camera, times)


def resolution(args: argparse.Namespace, rec: Any) -> tuple[int, int]:
    """``--resolution``, else the default 480x640 where it fits the sensor, else the largest
    centred crop in multiples of 40 that fits (said on stderr, the output's first line)."""
    from neurofeat.input.crop import valid_crop_size

    if args.resolution is not None:
        return args.resolution
    if rec is None or (rec.height >= DEFAULT_HW[0] and rec.width >= DEFAULT_HW[1]):
        return DEFAULT_HW
    h, w = valid_crop_size(rec.height, rec.width)
    res = (min(h, DEFAULT_HW[0]), min(w, DEFAULT_HW[1]))
    print(
        f"# resolution {res[0]}x{res[1]}: the default {DEFAULT_HW[0]}x{DEFAULT_HW[1]} does not "
        f"fit the {rec.height}x{rec.width} sensor, so the largest centred crop in multiples of "
        "40 (--resolution to choose)",
        file=sys.stderr,
    )
    return res


def profiled_input(args: argparse.Namespace) -> tuple[Any, Any, str]:
    """The recording, the MCTS batch ``[1, 10, H, W]`` at its last event, and a description."""
    import torch

    rec = recording(args)
    args.resolution = res = resolution(args, rec)
    check_request_memory(args, args.model, rec, res)
    t_ref = rec.reference_times(1)[0]
    x = torch.from_numpy(rec.surface(t_ref, res))[None]
    at = since_start(t_ref, rec.t_range_us[0])
    return (
        rec,
        x,
        f"MCTS of {rec.source} at {at} from its first event (its last), {res[0]}x{res[1]}",
    )


def check_request_memory(args: argparse.Namespace, name: str, rec: Any, res: Any) -> None:
    """Refuse (:class:`neurofeat.input.memory.MemoryLimitError`) a network run at ``res`` whose
    surfaces and activations would not fit, before any surface is made: each surface is
    computed at the sensor's size, then cropped; an SNN adds its calibration surfaces."""
    from neurofeat.input.memory import activation_bytes, check_memory

    h, w = res
    sensor = (rec.height, rec.width) if rec is not None else (h, w)
    n = getattr(args, "calibration_samples", 0) + 2  # calibration, the input, detect's second
    check_memory(
        activation_bytes(h, w) + n * 10 * 4 * (sensor[0] * sensor[1] + h * w),
        f"{name} at {h}x{w} with {n - 2} calibration surfaces of a {sensor[0]}x{sensor[1]} sensor",
    )


def prepare_network(args: argparse.Namespace, name: str, recording: Any, resolution: Any) -> Any:
    """The network ``name`` as the commands build it (:func:`neurofeat.models.load_model`)
    from ``--weights``, ``--seed``, ``--calibration-samples``, ``--levels`` and ``--spiking``,
    the SNN calibrated on ``recording`` at ``resolution``."""
    from neurofeat.models import DEFAULT_WEIGHTS, RANDOM_WEIGHTS, load_model

    return load_model(
        name,
        recording=recording,
        resolution=resolution,
        # A --compare model gets the default weights, or random ones when --weights random.
        weights=args.weights
        if name == args.model or args.weights == RANDOM_WEIGHTS
        else DEFAULT_WEIGHTS,
        seed=args.seed,
        calibration_samples=args.calibration_samples,
        D=args.levels,
        sites=args.spiking,
        # the --compare baseline runs ungated
        gated=bool(getattr(args, "gated", False)) and name == args.model,
    )


def event_stream(
    args: argparse.Namespace, source: Any = None
) -> tuple[Any, tuple[int, int], int, int, str]:
    """``(chunks(t_start, t_end), sensor_hw, t_first, t_last, name)`` of ``source`` (from
    :func:`open_events`; opened here unless given): the events streamed in time order, for
    surfaces along the recording (``--every`` / ``--windows``). Camera files, ECD
    ``events.txt`` and HDF5 / ``.npz`` files stream from disk; other recordings are in memory."""
    from neurofeat.data import ECDSequence
    from neurofeat.input.recording import Recording

    source = open_events(args) if source is None else source
    if isinstance(source, Recording):
        step = 1 << 20

        def from_memory(t_start: int, t_end: int) -> Any:
            events = source.events
            for i in range(0, len(events), step):
                yield events.slice(i, min(i + step, len(events)))

        t_first, t_last = source.t_range_us
        return from_memory, (source.height, source.width), t_first, t_last, source.source
    scan = source.scan()  # cached on the source: the calibration windows reuse it

    def from_disk(t_start: int, t_end: int) -> Any:
        if isinstance(source, ECDSequence):  # an ECD events.txt streams from its start
            return source.iter_events()
        return source.iter_events(t_start, t_end)

    name = str(getattr(source, "path", args.events))
    return from_disk, tuple(source.sensor_hw), scan.t_first_us, scan.t_last_us, name
