# Fig. 7 of Guix et al.: Robot 2 (light red, Ky 0.526 N/m, range 0-110 uN) makes three
# control pushes against a fixed object (~30 uN in the paper), then carries a micro-part
# across the workspace into a dock. Without force guiding the paper's operator reached
# ~50 uN; with a 20 uN threshold, ~25 uN. Run it both ways:
#   ufsmm-sim scenario transport.yaml --guiding on     (default)
#   ufsmm-sim scenario transport.yaml --guiding off    (exits 1: forces above the threshold)
# Unguided, the autopilot behaves like an operator without the readout: full pull into the
# contacts. Guided, it scales its pull down above half the threshold (release at 80%),
# slows down near contacts and caps the control pushes below the threshold.
# The carry runs along the dish's x axis (it ran along y = 800 um until issue 13's second
# wave): pulling along x at y = +-800 um the rig's coils need 2.0-2.2 A for 4 uN and saturate
# one coil (2.7 A, 90% of its limit) at 10 uN, where the allocation turns the robot's heading
# up to 3 degrees against the command and flips between two solutions frame to frame (+-5
# degrees of heading at a 1.7 mm/s push); the part then slid off the probe on 7 of 10 seeds.
# On the x axis 10 uN takes 1.6-2.1 A. The block moved below the row with it.
schema_version: 1
name: transport
description: "Fig. 7: three control pushes on a fixed block, then carry a part into a dock, 20 uN threshold"
robot: 2
seed: 0
duration_s: 60
threshold_uN: 20.0
threshold_axis: magnitude
start_pose: {x_um: -1500, y_um: -1800, theta_deg: 0}
parts:
  - {name: part, shape: square, size_um: [150], thickness_um: 70, pose: {x_um: -1200, y_um: 0, theta_deg: 0}}
obstacles:
  - {name: block, size_um: [500, 200], pose: {x_um: -1500, y_um: -700, theta_deg: 0}}
  - {name: dock, size_um: [200, 700], pose: {x_um: 1600, y_um: 0, theta_deg: 0}}
tasks:
  - {press: {x_um: -1500, y_um: -800}, heading_deg: 0, force_uN: 30, repeat: 3}
  - {push: part, to: {x_um: 1420, y_um: 0}, tolerance_um: 50}
controller:
  type: autopilot
  guiding: true
  travel_speed_um_s: 2000
  push_speed_um_s: 6000
  max_pull_uN: 40
tracker: {type: color}
camera: {effects: default}
outputs: {video: true, session: true}
