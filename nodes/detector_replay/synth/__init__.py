"""`mot3d synth`: a deterministic synthetic driving scenario written in the KITTI tracking layout.

The scene (`scene`, `road`, `motion`: the world as functions of continuous time) is kept apart
from the sensor models that sample it (`rig`: calibration and projection, `labels`: the camera
labelling model, `detector`: a PointRCNN-like detector, `poses`: the ego pose source), and from
`writer`, which puts them together into a data set folder.
"""
