"""Synthetic data: a small textured room rendered along hand-held trajectories.

The frames are written in the layout of a real dataset (for the tests and the demo).

- :mod:`hgloc.synth.room`: the room (a 4 x 3 x 2.6 m box with furniture, z up, floor at
  ``z = 0``) and its procedural textures;
- :mod:`hgloc.synth.render`: the Kinect-like pinhole camera (OpenCV axes) and ray casting;
- :mod:`hgloc.synth.trajectories`: smooth camera paths, one per sequence, from ``(seed, seq)``;
- :mod:`hgloc.synth.writer`: the one writer of every dataset layout (also used by the tests);
- :mod:`hgloc.synth.synthesize`: :func:`synth_scene` / ``hgloc synth``.

Names are resolved lazily, so that importing this package pulls in neither torch nor kornia.
"""

from __future__ import annotations

from hgloc.core.lazy import lazy_exports

_EXPORTS = {
    "OBJECT_BOXES": "hgloc.synth.room",
    "ROOM_BOUNDS": "hgloc.synth.room",
    "INVALID_DEPTH": "hgloc.synth.render",
    "MAX_DEPTH_M": "hgloc.synth.render",
    "MIN_DEPTH_M": "hgloc.synth.render",
    "intrinsics_matrix": "hgloc.synth.render",
    "render_frames": "hgloc.synth.render",
    "DEFAULT_FRAMES": "hgloc.synth.trajectories",
    "trajectory": "hgloc.synth.trajectories",
    "LAYOUTS": "hgloc.synth.writer",
    "SynthConfig": "hgloc.synth.synthesize",
    "run_synth": "hgloc.synth.synthesize",
    "synth_scene": "hgloc.synth.synthesize",
}

__getattr__, __all__ = lazy_exports(__name__, _EXPORTS)
