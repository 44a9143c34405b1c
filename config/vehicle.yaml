# The vehicle, said once (docs/scenarios.md, docs/guard.md): the plan guard's footprint, the
# scenario scorer's footprint and feasibility limits, and the feasible stop plan all read it.
# RELLIS-3D was recorded on a Clearpath Warthog (about 1.52 m long, 1.38 m wide, 5 m/s top).
footprint:                  # a rectangle on base_link (x forward, y left), metres
  front_m: 0.76             # base_link to the front bumper
  rear_m: 0.76              # base_link to the rear bumper
  half_width_m: 0.7         # half the vehicle's width
  margin_m: 0.2             # clearance added on every side
limits:
  max_speed_mps: 5.0
  max_decel_mps2: 2.5       # a firm brake on loose ground; an instant halt from speed breaks it
  max_accel_mps2: 1.5
  max_curvature_per_m: 0.5  # a 2 m turning radius
  max_lateral_accel_mps2: 2.5
  tolerance: 0.1            # plans may exceed a limit by this fraction (integration, rounding)
