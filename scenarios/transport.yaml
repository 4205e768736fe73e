# Fig. 7 of Guix et al.: Robot 2 (light red, Ky 0.526 N/m, range 0-110 uN) makes three
# control pushes against a fixed object (~30 uN in the paper), then carries a micro-part
# across the workspace into a dock. Without force guiding the paper's operator reached
# ~50 uN; with a 20 uN threshold, ~25 uN. Run it both ways:
#   ufsmm-sim scenario transport.yaml --guiding on     (default)
#   ufsmm-sim scenario transport.yaml --guiding off    (exits 1: forces above the threshold)
# Unguided, the autopilot behaves like an operator without the readout: full pull into the
# contacts. Guided, it scales its pull down above half the threshold (release at 80%),
# slows down near contacts and caps the control pushes below the threshold.
schema_version: 1
name: transport
description: "Fig. 7: three control pushes on a fixed block, then carry a part into a dock, 20 uN threshold"
robot: 2
seed: 0
duration_s: 60
threshold_uN: 20.0
threshold_axis: magnitude
start_pose: {x_um: -1500, y_um: -1200, theta_deg: 0}
parts:
  - {name: part, shape: square, size_um: [150], thickness_um: 70, pose: {x_um: -1200, y_um: 800, theta_deg: 0}}
obstacles:
  - {name: block, size_um: [500, 200], pose: {x_um: -1500, y_um: 100, theta_deg: 0}}
  - {name: dock, size_um: [200, 700], pose: {x_um: 1600, y_um: 800, theta_deg: 0}}
tasks:
  - {press: {x_um: -1500, y_um: 0}, heading_deg: 0, force_uN: 30, repeat: 3}
  - {push: part, to: {x_um: 1420, y_um: 800}, tolerance_um: 50}
controller:
  type: autopilot
  guiding: true
  travel_speed_um_s: 2000
  push_speed_um_s: 6000
  max_pull_uN: 40
tracker: {type: color}
camera: {effects: default}
outputs: {video: true, session: true}
