# Experiment 1 of the paper (Table 1): visit four EE targets in order while an airborne
# ball (red) and a ground ball (green) cross the route at 2 m/s, around static obstacles.
# Start: base x, y uniform in [-0.2, 0.2] m, heading uniform in [0, 2 pi), from the seed.
# Run:   sewb run                     (this file is the default)
#        sewb run diagrams/exp1_dynamic.yaml --controller cbf --seed 3
name: exp1_dynamic
random_seed: 0
time_limit_s: 60.0
task:
  targets:
  - [-6.0, 4.0, 0.68]
  - [-0.1, 4.3, 0.78]
  - [0.1, 4.3, 0.76]
  - [6.6, 1.0, 0.76]
  tolerance_m: 0.05
  # A method stuck in front of an obstacle (the plain CBF's pseudo-equilibrium) ends 10 s
  # after its last 2 cm of progress, "stalled", instead of running to the time limit.
  stall_timeout_s: 10.0
obstacles:
# Airborne, at arm height: sweeps a 12 m line across the first and second legs, so it
# crosses the route every few seconds.
- name: air_ball
  radius: 0.1
  kind: airborne
  motion: !BackAndForth
    a: [-1.0, -2.0, 0.9]
    b: [-1.0, 10.0, 0.9]
    speed: 2.0
# On the ground: sweeps a 12 m line across the last leg (targets 3 -> 4).
- name: ground_ball
  radius: 0.2
  kind: ground
  motion: !BackAndForth
    a: [4.8, -5.0, 0.2]
    b: [4.8, 7.0, 0.2]
    speed: 2.0
    phase_s: 1.0
static_obstacles:
- !Cylinder
  name: pillar_1
  center_xy: [-3.5, 2.33]
  radius: 0.3
  height: 1.2
- !Box
  name: crate
  center: [-2.0, 4.2, 0.4]
  size: [0.6, 0.6, 0.8]
- !Cylinder
  name: pillar_2
  center_xy: [3.0, 2.85]
  radius: 0.35
  height: 1.2
predictor:
  horizon_s: 0.25
  rate_hz: 100.0
  measurement_noise_m: 0.003
  process_noise: 10.0
driver:
  time_step_s: 0.002
  measurement_rate_hz: 100.0
  measurement_noise_m: 0.003
