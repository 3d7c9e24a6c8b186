# As kitti_train.yaml, with the tracker compensating ego motion with the ORB-SLAM3 poses, at 100 frames/s.
endpoint: tcp/127.0.0.1:7447
params: {data: null, out: runs/kitti_ego_orbslam3}  # mot3d launch launch/kitti_ego_orbslam3.yaml --param data=DIR [--param out=OUT]
log_dir: ${out}/logs
out: ${out}
nodes:
  - name: evaluator
    node: evaluator
    args: {categories: "Car,Pedestrian,Cyclist", iou: 3d, mode: default}
  - name: tracker
    node: tracker
    args: {detector: pointrcnn, mode: default, ego: orbslam3}
  - name: detector_replay
    node: detector_replay
    max_restarts: 0
    args: {data: "${data}", poses: orbslam3, rate: 100, wait_for: "tracker,evaluator"}
