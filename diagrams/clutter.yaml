# Clutter (not in the paper): twelve boxes and cylinders, 0.3-0.7 m across, drawn from the
# seed between the start and two EE targets; some gaps between them are narrower than the
# base. A ground ball sweeps a line across the way to the targets at 1.5 m/s, 1.4 m short
# of them: the base crosses its sweep, and reaches them from beyond it. The route over the map
# (controller.route) leads SEWB round them; the run folder's scenario.yaml holds the
# scene as drawn.
# Run:   sewb run diagrams/clutter.yaml --seed 3
#        sewb run diagrams/clutter.yaml --seed 3 --set "controller: {route: false}"
name: clutter
random_seed: 0
time_limit_s: 60.0
start:
  x_range: [-0.2, 0.2]
  y_range: [-0.2, 0.2]
  yaw_range: [-0.5, 0.5]
task:
  targets:
  - [6.4, 1.0, 0.75]
  - [6.4, -1.2, 0.9]
  tolerance_m: 0.05
  stall_timeout_s: 15.0
obstacles:
- name: ground_ball
  radius: 0.2
  kind: ground
  motion: !BackAndForth
    a: [5.0, -4.0, 0.2]
    b: [5.0, 4.0, 0.2]
    speed: 1.5
static_obstacles:
- !Clutter
  count: 12
  x_range: [0.8, 4.5]
  y_range: [-2.0, 2.0]
  size_range_m: [0.3, 0.7]
  height_range_m: [0.6, 1.2]
  box_fraction: 0.5
  min_gap_m: 0.2
  keep_out_m: 0.8
predictor:
  horizon_s: 0.25
  rate_hz: 100.0
  measurement_noise_m: 0.003
  process_noise: 10.0
driver:
  time_step_s: 0.002
  measurement_rate_hz: 100.0
  measurement_noise_m: 0.003
