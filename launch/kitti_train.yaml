# The streaming pipeline on the shared KITTI train split (run from the repository root):
#   mot3d launch launch/kitti_train.yaml --param data=../shared/kitti
# detector_replay -> tracker -> evaluator; watch it with `mot3d monitor`, record it with a recorder node.
endpoint: tcp/127.0.0.1:7447
params: {data: null, out: runs/kitti_train}  # mot3d launch launch/kitti_train.yaml --param data=DIR [--param out=OUT]
log_dir: ${out}/logs
out: ${out}
shutdown_timeout_s: 5
nodes:
  - name: evaluator
    node: evaluator
    args: {categories: "Car,Pedestrian,Cyclist", iou: 3d, threshold: 0.25, mode: default, period: 1.0}
  - name: tracker
    node: tracker
    max_restarts: 3
    args: {detector: pointrcnn, categories: "Car,Pedestrian,Cyclist", mode: default, ego: none}
  - name: detector_replay
    node: detector_replay
    max_restarts: 0
    args: {data: "${data}", detector: pointrcnn, rate: 10, wait_for: "tracker,evaluator"}
