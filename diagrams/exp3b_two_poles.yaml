# Experiment 3b of the paper (§6.3): two people attack at once, one pole at the base and
# one at the arm.
# The robot stands still with its EE on a fixed target; one attack per pole per run, both
# at about the same time, drawn from the seed: a stab (a thrust through a point on the
# base or the arm, and back) or a swing (an arc through it), at about 1.5 m/s; the base's
# from any side but straight behind, the arm's from the front or at an oblique angle. The
# EE must dodge and return. Each pole's tip is a 4 cm sphere, its shaft a 3 cm capsule
# from the tip to the hands, tracked by a second marker there (a ShaftEnd obstacle;
# delete those for the tips alone).
# Run:   sewb run diagrams/exp3b_two_poles.yaml --seed 3
#        sewb bench diagrams/exp3b_two_poles.yaml --controllers sewb,neo --trials 100
name: exp3b_two_poles
random_seed: 0
time_limit_s: 7.0
start:
  x_range: [0.0, 0.0]
  y_range: [0.0, 0.0]
  yaw_range: [0.0, 0.0]
task:
  targets:
  - [0.45, 0.0, 0.85]
  tolerance_m: 0.05
  hold_last: true  # keep servoing the target: the EE returns after each attack
obstacles:
- name: pole_base
  radius: 0.04
  kind: pole
  motion: !PoleAttack
    kinds: [stab, swing]
    # inside the base cylinder (radius 0.35 m about (0.1, 0), 0-0.4 m high): the tip meets
    # its side on the way in
    aim: {low: [0.0, -0.15, 0.15], high: [0.2, 0.15, 0.35]}
    approach_yaw_deg: [-150.0, 150.0]
    approach_pitch_deg: [0.0, 15.0]
    speed_range: [1.3, 1.7]
    start_time_range_s: [1.5, 2.5]
    reach_m: 1.3
    overshoot_m: 0.1
    hold_s: 0.3
    sweep_deg: 120.0
    withdraw_m: 1.0
    swing_tilt_deg: [0.0, 0.0]
- name: pole_arm
  radius: 0.04
  kind: pole
  motion: !PoleAttack
    kinds: [stab, swing]
    # points on links 4-7 and the hand in the held posture (base at the origin, facing +x)
    aim: {low: [0.0, -0.1, 0.85], high: [0.45, 0.1, 1.1]}
    approach_yaw_deg: [-60.0, 60.0]  # the person stands in front, or up to 60 deg aside
    approach_pitch_deg: [-10.0, 25.0]
    speed_range: [1.3, 1.7]  # tip speed [m/s]
    start_time_range_s: [1.5, 2.5]
    reach_m: 1.3
    overshoot_m: 0.1
    hold_s: 0.3
    sweep_deg: 120.0
    withdraw_m: 1.0
    swing_tilt_deg: [-30.0, 30.0]
- name: pole_base_shaft  # the pole's shaft: a 3 cm capsule from the tip to a marker at the hands
  radius: 0.015
  kind: shaft
  motion: !ShaftEnd {pole: pole_base}
- name: pole_arm_shaft  # the pole's shaft: a 3 cm capsule from the tip to a marker at the hands
  radius: 0.015
  kind: shaft
  motion: !ShaftEnd {pole: pole_arm}
controller:
  d_m: 0.25
predictor:
  horizon_s: 0.25
  rate_hz: 100.0
  measurement_noise_m: 0.003
  process_noise: 50.0
driver:
  time_step_s: 0.002
  measurement_rate_hz: 100.0
  measurement_noise_m: 0.003
