"""Event-camera data: dataset readers (ECD, EDS, TUM-VIE, DSEC), layout detection, a simulator,
supervision labels.

Events everywhere are :class:`EventChunk` arrays with ``t`` in int64 microseconds, ``x``/``y``
int32 column/row and ``p`` int8 in ``{0, 1}``. Poses are camera-to-world
(:class:`PoseTrajectory`, quaternions ``qx qy qz qw``).
"""

from .detect import UnsupportedSequenceError, detect_layout, open_sequence
from .ecd import ECDSequence, read_calib_txt, read_groundtruth_txt, write_ecd_sequence
from .eds import EDSSequence, detect_eds_layout, find_eds_calibration
from .events import DatasetFormatError, EventChunk, concatenate_events, iter_time_windows
from .hdf5_events import (
    DSEC_LAYOUT,
    TUMVIE_LAYOUT,
    DSECEvents,
    H5EventFile,
    H5EventLayout,
    TUMVIEEvents,
)
from .kalibr import KalibrCamera, read_kalibr_camchain
from .labeller import ClassicalLabeller, LabellerConfig, match_by_geometry, match_by_ransac
from .labels import KeypointLabels, LabelStore, MatchLabels
from .sequence import CameraIntrinsics, PoseTrajectory
from .simulator import (
    EventModelConfig,
    Scene,
    SimulatedSequence,
    SimulatorConfig,
    SmoothTrajectory,
    TexturedPlane,
    TrajectoryConfig,
    make_scene,
    simulate,
)
from .tumvie import (
    KannalaBrandtCamera,
    TUMVIESequence,
    find_tumvie_calibration,
    read_basalt_calibration,
    read_mocap_txt,
)

__all__ = [
    "DSEC_LAYOUT",
    "TUMVIE_LAYOUT",
    "CameraIntrinsics",
    "ClassicalLabeller",
    "DSECEvents",
    "DatasetFormatError",
    "ECDSequence",
    "EDSSequence",
    "EventChunk",
    "EventModelConfig",
    "H5EventFile",
    "H5EventLayout",
    "KalibrCamera",
    "KannalaBrandtCamera",
    "KeypointLabels",
    "LabelStore",
    "LabellerConfig",
    "MatchLabels",
    "PoseTrajectory",
    "Scene",
    "SimulatedSequence",
    "SimulatorConfig",
    "SmoothTrajectory",
    "TUMVIEEvents",
    "TUMVIESequence",
    "UnsupportedSequenceError",
    "TexturedPlane",
    "TrajectoryConfig",
    "concatenate_events",
    "detect_eds_layout",
    "detect_layout",
    "find_eds_calibration",
    "find_tumvie_calibration",
    "iter_time_windows",
    "make_scene",
    "open_sequence",
    "read_basalt_calibration",
    "match_by_geometry",
    "match_by_ransac",
    "read_calib_txt",
    "read_groundtruth_txt",
    "read_kalibr_camchain",
    "read_mocap_txt",
    "simulate",
    "write_ecd_sequence",
]
