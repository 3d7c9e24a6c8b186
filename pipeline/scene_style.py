"""How the Foxglove scene is drawn (pipeline/foxglove_scene.py): the trail and arrow lengths and
the colours, as plain values.

A module of their own because the viewer node's settings take their defaults from here, and those
settings build the options of `mot3d run` and `mot3d demo`: reading them must not load numpy and
the codecs, which the conversion needs (mot3d/cli.py: a command's heavy imports happen in its `run`).
"""

TRAIL_FRAMES = 10  # frames of a track's trail
ARROW_FRAMES = 10  # the velocity arrow shows the motion over this many frames (1 s for KITTI's 10 Hz)
GROUNDTRUTH_COLOR = (0.85, 0.85, 0.85, 0.25)
DETECTION_COLOR = (1.0, 0.85, 0.1, 0.35)
TRACK_ALPHA = 0.55
