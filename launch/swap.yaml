# Detector swap mid-run (run from the repository root: mot3d launch launch/swap.yaml --param data=../shared/kitti).
# detector_replay publishes PointRCNN detections of two train sequences at 20 frames/s;
# examples/noisy_detector.py republishes them perturbed as detections/noisy and, after frame 80,
# asks the tracker to switch to them. The evaluator publishes overall metrics and, per detection
# source, mot/@metrics/evaluator/pointrcnn and .../noisy; watch them with `mot3d monitor` on the
# endpoint below. The recorder writes everything to runs/swap/recording.mcap
# (`mot3d record --info runs/swap/recording.mcap`).
endpoint: tcp/127.0.0.1:7447
params: {data: null, out: runs/swap}  # mot3d launch launch/swap.yaml --param data=DIR [--param out=OUT]
log_dir: ${out}/logs
out: ${out}
nodes:
  - name: recorder
    node: recorder
    max_restarts: 0
    args: {out: "${out}/recording.mcap", until_gone: "noisy_detector,tracker,evaluator"}  # detector_replay lingers until the recorder left
  - name: evaluator
    node: evaluator
    args: {period: 0.5}
  - name: tracker
    node: tracker
    args: {detector: pointrcnn, eos_from: noisy_detector}  # noisy_detector forwards the end of each stream after its last frame
  - name: noisy_detector
    node: examples/noisy_detector.py
    max_restarts: 0
    args: {input: pointrcnn, output: noisy, sigma: 0.3, drop: 0.2, switch_tracker: tracker, switch_at_frame: 80}
  - name: detector_replay
    node: detector_replay
    max_restarts: 0
    args: {data: "${data}", seqs: "0000,0003", rate: 20, wait_for: "recorder,evaluator,tracker,noisy_detector"}
