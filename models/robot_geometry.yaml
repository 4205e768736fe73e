# uFSMM geometry: the reading of Fig. 2 of Guix et al. (shared/seed) and the rules that lay
# each Table I robot out from it. All lengths in micrometres. ufsmm_sim/geometry.py derives
# every position from this file (the README's physics section says why each rule holds).
#
# Robot frame: origin at the centre of the W1 x H1 footprint, +y from the body towards the
# probe (the push direction), +x to the robot's right, z up from the dish floor. Positions
# along y are given here as distances from the robot's rear edge ("from_rear"), because H1
# differs between robots (below).
#
# The paper lists W1 = 719-735, H1 = 1144-1283, W2 = 300, H2 = 555, x1 = 25, d1 = 45,
# l1 = 50, l2 = 122, d2 = 80, x2 = 60, x3 = 225 and a thickness of 80 um without saying which
# feature each labels. This file's reading:
#   W1 x H1  outer footprint of frame + probe; W1 = 730 for every robot; H1 per robot (below)
#   W2 x H2  nickel body (the only feature of that size in Fig. 1-2 and Fig. 6)
#   x1       inset of the Ni body from the rear edge of the frame
#   d1       width of the probe stem, of the probe base and of the PDMS spring beams
#   l1       gap between spring beams (meander pitch = d1 + l1) and the T-bar's depth
#   l2       length of one spring beam
#   d2       diameter of both circular fiducials. Checked on the rig frame of Fig. 6c
#            (ufsmm_sim/appearance.py, tests/test_appearance.py): at the robot's width
#            (78 px = W1) its body fiducial is 8.1 px = 76 um at half contrast, the twin's
#            80 um disc 8.3-8.6 px there; no other label is as near (d1 = 45, l1 = 50)
#   x2       width of the frame's side rails around the spring window
#   x3       lateral offset of the body fiducial from the centre line, and the width of each
#            spring meander
# The Ni thickness is not given: 100 um is a stock thickness for photo-etched nickel foil
# (the paper's supplier, Fotofab, etches foil); it sets the magnetic moment, which the
# twin-vs-real fit identifies from data (`ni_volume_scale`).
#
# Hard stops (Table I: "the maximum force ... before the deflected spring contacts the silicon
# frame"). Each robot's travel is range / K per axis (robots.yaml); the layout puts its rigid
# stop faces exactly that far from the probe at rest:
#   -y  the probe base's rear face (and the disc's, flush with it) meets the rear plate's
#       front edge (the "ledge", 10 um in front of the Ni body, so the probe fiducial can
#       never slide under the Ni body);
#   +-x the probe base's ends meet the rails' inner faces (probe base half-width = window
#       half-width 305 - x travel), and the rails reach far enough forward that the ends still
#       overlap them at the full +y deflection;
#   +y  no rigid stop: a catch in front of the probe would have to let the stem through with
#       +-x travel of play on both sides and still overlap the probe, i.e. a window at least
#       d1/2 + 2 x travel = 321 um wide each side for robot 7, wider than the 305 (307.5 at
#       W1 = 735) the footprint allows. Table I's range is measured pushing the end effector,
#       i.e. towards -y; the twin's +y hard stop is the joint limit at the same travel.
# H1 is then the shortest footprint that holds the probe base's travel, the spring region and
# the T-bar's -y travel in front of the rails and the spring, and at least the paper's 1144:
# 1144-1274 um across Table I (inside the paper's 1144-1283).
schema_version: 2
thickness_um: 80
footprint:
  width_um: 730                  # W1
  height_um: [1144, 1283]        # H1: the paper's range; each robot gets the shortest that fits
frame:
  rails_width_um: 60             # x2
  ledge_ahead_of_ni_um: 10       # rear plate front edge (the -y stop face) ahead of the Ni body
nickel:
  width_um: 300                  # W2
  height_um: 555                 # H2
  thickness_um: 100              # not in the paper; see above
  rear_inset_um: 25              # x1
fiducials:
  diameter_um: 80                # d2
  body_centre_from_rear_um: [225, 270]   # on the silicon beside the Ni body (x3)
spring:
  beam_width_um: 45              # d1
  beam_gap_um: 50                # l1
  beam_length_um: 122            # l2
  meander_width_um: 225          # x3
probe:
  base_height_um: 45             # d1: the cross-bar whose faces are the -y and x stops
  disc_diameter_um: 130          # carries the probe fiducial; rear flush with the base's
  stem_width_um: 45              # d1
  depth_um: 50                   # l1: depth of the end effector (T-bar)
stops:
  clearance_um: 5                # least gap between probe and frame/spring region at rest
  engagement_um: 5               # the base's ends still overlap the rails at full +y travel
  front_margin_um: 5             # the end effector's face stays this far ahead at full -y
end_effectors:
  # The three designs of Sec. II, as the twin models them (widths of the contact face):
  t_bar:  {kind: bar,    width_um: 300}          # flat face for pushing polygonal parts
  fork:   {kind: fork,   width_um: 300, prong_um: 60, notch_um: 150}  # V-notch for round parts/cells
  paddle: {kind: bar,    width_um: 500}          # wide face for long parts
