# The streaming pipeline on two shared KITTI train sequences with a live Foxglove view (run from the
# repository root):
#   mot3d launch launch/kitti_viewer.yaml --param data=../shared/kitti
# Open Foxglove -> Open connection -> Foxglove WebSocket -> ws://127.0.0.1:8765, then
# Layouts -> Import from file -> launch/foxglove_layout.json. The replay goes at the sensor's 10 Hz with
# the ORB-SLAM3 poses (so the tracks' trails are in the world frame); the viewer leaves 2 s after the
# tracker and the evaluator.
endpoint: tcp/127.0.0.1:7447
params: {data: null, out: runs/kitti_viewer}  # mot3d launch launch/kitti_viewer.yaml --param data=DIR [--param out=OUT]
log_dir: ${out}/logs
out: ${out}
nodes:
  - name: viewer
    node: viewer
    max_restarts: 0
    args: {port: 8765, until_gone: "tracker,evaluator"}
  - name: evaluator
    node: evaluator
    args: {categories: "Car,Pedestrian,Cyclist", period: 1.0}
  - name: tracker
    node: tracker
    args: {detector: pointrcnn, categories: "Car,Pedestrian,Cyclist", ego: orbslam3}
  - name: detector_replay
    node: detector_replay
    max_restarts: 0
    args: {data: "${data}", seqs: "0000,0017", poses: orbslam3, rate: 10, wait_for: "viewer,tracker,evaluator"}
