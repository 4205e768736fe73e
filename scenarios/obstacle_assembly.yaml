# Fig. 8(b) of Guix et al.: Robot 2 assembles a rectangular and a square SU-8 part against
# fixed obstacles under a 10 uN threshold on the robot's y-axis (its push axis). The
# obstacles form a corner; the rectangle goes against the wall 30 um from the post, the
# square beside it against the same wall, 95 um clear of it (the part detector cannot split
# two touching parts: both silhouettes merge into one dark blob).
# The post is 320 um long (it was 500 um until issue 13), from y = 705 um: the robot's frame is
# 730 um wide and the rectangle 300 um, so with the rectangle against the wall beside the post
# the frame's front corners (robot 2's rails end 407.5 um ahead of its centre) reach
# y = 656 um, under the post; a 500 um post (down to y = 525 um) left the rectangle's place
# reachable only with the post inside the robot's spring window. The planner refuses that
# push; the first wave's autopilot pressed the robot's rail on the post for 58 s (seed 0).
# Now the frame passes 49 um below the post and the probe 30 um or more beside it. The goals
# moved with it (rectangle 30 um, square 50 um to the right of the first wave's): the probe's
# 300 um face must pass the post and the placed rectangle with room for the planner's 20 um
# push margin.
schema_version: 1
name: obstacle_assembly
description: "Fig. 8b: rectangle and square pushed against fixed obstacles, 10 uN threshold on y"
robot: 2
seed: 0
duration_s: 60
threshold_uN: 10.0
threshold_axis: y
start_pose: {x_um: 0, y_um: -1600, theta_deg: 0}
parts:
  - {name: rect, shape: rectangle, size_um: [300, 150], thickness_um: 70, pose: {x_um: -600, y_um: -300, theta_deg: 0}}
  - {name: square, shape: square, size_um: [150], thickness_um: 70, pose: {x_um: 500, y_um: -300, theta_deg: 0}}
obstacles:
  - {name: wall, size_um: [1800, 150], pose: {x_um: 0, y_um: 1100, theta_deg: 0}}
  - {name: post, size_um: [150, 320], pose: {x_um: -825, y_um: 865, theta_deg: 0}}
tasks:
  - {push: rect, to: {x_um: -570, y_um: 945}, tolerance_um: 50}
  - {push: square, to: {x_um: -250, y_um: 945}, tolerance_um: 50}
controller:
  type: autopilot
  guiding: true
  travel_speed_um_s: 1500
  push_speed_um_s: 600
  max_pull_uN: 20
tracker: {type: color}
camera: {effects: default}
outputs: {video: true, session: true}
