# uFSMM geometry, read from Fig. 2 of Guix et al. (shared/seed). All lengths in micrometres,
# in the robot frame: origin at the centre of the W1 x H1 footprint, +y from the body towards
# the probe (the push direction), +x to the robot's right, z up from the dish floor.
#
# The paper lists W1 = 719-735, H1 = 1144-1283, W2 = 300, H2 = 555, x1 = 25, d1 = 45,
# l1 = 50, l2 = 122, d2 = 80, x2 = 60, x3 = 225 and a thickness of 80 um without saying which
# feature each labels. This file's reading (also in the README's physics section):
#   W1 x H1  outer footprint of frame + probe (mid-range values taken: 730 x 1200)
#   W2 x H2  nickel body (the only feature of that size in Fig. 1-2 and Fig. 6)
#   x1       inset of the Ni body from the rear edge of the frame
#   d1       width of the probe stem and of the PDMS spring beams
#   l1       gap between spring beams (meander pitch = d1 + l1) and the T-bar's depth
#   l2       length of one spring beam
#   d2       diameter of both circular fiducials
#   x2       width of the frame's side rails around the spring window
#   x3       lateral offset of the body fiducial from the centre line, and the width of each
#            spring meander
# The Ni thickness is not given: 100 um is a stock thickness for photo-etched nickel foil
# (the paper's supplier, Fotofab, etches foil); it sets the magnetic moment, which the
# twin-vs-real fit identifies from data (`ni_volume_scale`).
schema_version: 1
thickness_um: 80
footprint: {width_um: 730, height_um: 1200}
frame:
  rear_plate: {x_um: [-365, 365], y_um: [-600, -40]}
  rails_width_um: 60        # x2
  rails_y_um: [-40, 330]
nickel:
  width_um: 300             # W2
  height_um: 555            # H2
  thickness_um: 100         # not in the paper; see above
  rear_inset_um: 25         # x1
fiducials:
  diameter_um: 80           # d2
  body_centre_um: [225, -330]   # on the silicon beside the Ni body (x3, mid-body)
  probe_centre_um: [0, 140]     # on the probe's disc, inside the spring window
spring:
  beam_width_um: 45         # d1
  beam_gap_um: 50           # l1
  beam_length_um: 122       # l2
  meander_width_um: 225     # x3
  y_centre_um: 150
probe:
  disc_diameter_um: 130
  stem_width_um: 45         # d1
  front_y_um: 600           # front face of the end-effector at zero deflection (H1 / 2)
  depth_um: 50              # l1: depth of the T-bar
end_effectors:
  # The three designs of Sec. II, as the twin models them (widths of the contact face):
  t_bar:  {kind: bar,    width_um: 300}          # flat face for pushing polygonal parts
  fork:   {kind: fork,   width_um: 300, prong_um: 60, notch_um: 150}  # V-notch for round parts/cells
  paddle: {kind: bar,    width_um: 500}          # wide face for long parts
