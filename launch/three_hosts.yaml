# The pipeline over three hosts, with mutual TLS and the generated access control (README "Several hosts"):
# the LiDAR host replays the detections, the perception host tracks, the logging host evaluates and records.
#   mot3d certs --launch launch/three_hosts.yaml --param data=DIR --out runs/three_hosts/certs   # once
#   mot3d launch launch/three_hosts.yaml --param data=DIR --host lidar        # on 10.231.0.1
#   mot3d launch launch/three_hosts.yaml --param data=DIR --host perception   # on 10.231.0.2
#   mot3d launch launch/three_hosts.yaml --param data=DIR --host logging --out runs/three_hosts/out   # on 10.231.0.3
#   mot3d monitor --launch launch/three_hosts.yaml --param data=DIR --host logging   # anywhere that reaches it
# Hosts may start in any order. `mot3d bench hosts` runs exactly this in three network namespaces.
params: {data: null, run: runs/three_hosts}
hosts: {lidar: 10.231.0.1, perception: 10.231.0.2, logging: 10.231.0.3}
port: 7447                # each host's router listens on <address>:7447 (tls/ with security)
lease_s: 3                # a host silent for 3 s is lost: its nodes show dead everywhere
security: {certs: "${run}/certs"}
log_dir: ${run}/logs
shutdown_timeout_s: 5
nodes:
  - name: recorder
    node: recorder
    host: logging
    max_restarts: 0
    args: {out: "${run}/recording.mcap", until_gone: "tracker,evaluator", linger: 0.3}
  - name: evaluator
    node: evaluator
    host: logging
    args: {categories: "Car,Pedestrian,Cyclist", iou: 3d, mode: default, period: 1.0}
  - name: tracker
    node: tracker
    host: perception
    args: {detector: pointrcnn, mode: default, ego: none}
  - name: detector_replay
    node: detector_replay
    host: lidar
    max_restarts: 0
    args: {data: "${data}", seqs: "0000,0003", rate: 10, wait_for: "recorder,evaluator,tracker"}
