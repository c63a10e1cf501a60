"""Video: synthetic rotating-camera video, the demo clip, the feature tracker, and
video files in and tracks files out (OpenCV).

A camera that only rotates maps every image to the next by the homography of the
pure rotation, H(t) = A Q(t) A⁻¹ (eqs 2 with v = 0, and 6), whatever the depth of
the scene; so its video of a static scene is one picture warped frame by frame.

- :func:`synthesize_video` renders such a video in memory (:class:`SyntheticVideo`).
- :func:`render_demo` renders one to disk, a video file or a folder of PNGs, with a
  small textured object that moves on its own (:class:`MovingObject`), and writes
  the gyro log a real recording would have; it returns the truth (:class:`DemoTruth`).
- :class:`LKTracker` is the one feature tracker, fed one frame at a time;
  :func:`track_features` runs it over frames in memory.
- :func:`track_video` streams a video file or an image folder through it and
  attaches the gyro log (``camobs-jax track``); :func:`write_tracks_npz` writes the
  tracks file ``camobs-jax estimate`` reads.

One concept a module, the imports pointing one way (``tests/test_layers.py``):
:mod:`._opencv` the optional OpenCV import, :mod:`._homography` the rotation's image
motion, :mod:`._texture` the pictures, :mod:`._render` the renderer, :mod:`._files`
video files and image folders, :mod:`._demo` the demo clip, :mod:`._tracker` the
tracker, :mod:`._track_video` the file front end. The gyro log itself is
:mod:`camobs_jax._gyro_log` (no OpenCV needed).

OpenCV and scikit-image are optional dependencies (``pip install camobs-jax[video]``),
imported only when used."""

from ._demo import DemoTruth, render_demo
from ._files import IMAGE_SUFFIXES, VIDEO_SUFFIXES, write_frames
from ._homography import apply_homography, rotation_homography
from ._opencv import INSTALL_HINT
from ._render import MovingObject, SyntheticVideo, synthesize_video, tracks_from_video
from ._texture import DEMO_IMAGE, DEMO_OBJECT_IMAGE, MOSAIC, texture
from ._track_video import TrackingResult, TrackingStats, track_video, write_tracks_npz
from ._tracker import END_REASONS, LKTracker, TrackSet, track_features

__all__ = [
    "DEMO_IMAGE", "DEMO_OBJECT_IMAGE", "END_REASONS", "IMAGE_SUFFIXES", "INSTALL_HINT", "MOSAIC", "VIDEO_SUFFIXES",
    "DemoTruth", "LKTracker", "MovingObject", "SyntheticVideo", "TrackSet", "TrackingResult", "TrackingStats",
    "apply_homography", "render_demo", "rotation_homography", "synthesize_video", "texture", "track_features",
    "track_video", "tracks_from_video", "write_frames", "write_tracks_npz",
]
