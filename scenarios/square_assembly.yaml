# Fig. 8(a) of Guix et al.: Robot 3 (dark red spring, Ky 0.047 N/m, range 0-10 uN) moves
# four polygonal SU-8 parts (150 x 150 um, 70 um thick) from a straight line into a square
# under a 3 uN force-guiding threshold; in the paper no force exceeded it.
# Square: 500 um centre to centre, so the robot's 730 um wide body can reach every slot;
# the far corners are filled first so no push has to pass a placed part.
schema_version: 1
name: square_assembly
description: "Fig. 8a: four SU-8 squares from a line into a square, 3 uN threshold"
robot: 3
rig: default
backend: sim
seed: 0
duration_s: 90
threshold_uN: 3.0
threshold_axis: magnitude
start_pose: {x_um: 0, y_um: -1500, theta_deg: 0}
parts:
  - {name: A, shape: square, size_um: [150], thickness_um: 70, pose: {x_um: -900, y_um: 0, theta_deg: 0}}
  - {name: B, shape: square, size_um: [150], thickness_um: 70, pose: {x_um: -300, y_um: 0, theta_deg: 0}}
  - {name: C, shape: square, size_um: [150], thickness_um: 70, pose: {x_um: 300, y_um: 0, theta_deg: 0}}
  - {name: D, shape: square, size_um: [150], thickness_um: 70, pose: {x_um: 900, y_um: 0, theta_deg: 0}}
tasks:
  - {push: A, to: {x_um: -250, y_um: 1200}, tolerance_um: 50}
  - {push: D, to: {x_um: 250, y_um: 1200}, tolerance_um: 50}
  - {push: B, to: {x_um: -250, y_um: 700}, tolerance_um: 50}
  - {push: C, to: {x_um: 250, y_um: 700}, tolerance_um: 50}
controller:
  type: autopilot
  guiding: true
  travel_speed_um_s: 1500
  push_speed_um_s: 500
  max_pull_uN: 15
tracker: {type: color}
camera: {effects: default}
outputs: {video: true, session: true}
