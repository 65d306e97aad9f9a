# Experiment 2 of the paper (§6.2): the EE travels from (-1.5, -1.5, 1.1) to (2.6, 0.4, 0.8)
# through a large scene with ground obstacles and railings while balls are thrown at it.
# Each run draws from its seed the start pose and, for each ball, a throw at the robot:
# the launch time, an aim offset from the EE (hand, forearm), the speed the ball has
# there (1.5-2 m/s, the paper's "balls at up to 2 m/s"), the direction it comes from, its
# descent there and its flight time. At the launch the thrower aims at where the EE will
# be (its position and velocity then), stands at least 0.6 m off the robot, and throws
# so that the ball's path keeps 0.15 m off the robot until it nears the aim (a ball that
# would go through the base on its way is no throw at the arm); if no direction allows
# that, the aim goes up (at most 0.2 m), and if nothing does, the ball is not thrown
# (metrics.json: throws_not_made). Gravity
# fixes the rest: a ball that reaches the arm at 2 m/s after 0.3-0.5 s left the hand
# 0.5-1 m away and lower (from farther it could not arrive so slowly). The throw as drawn
# is in the run folder's scenario.yaml, the launch point and aim in metrics.json.
# The predictor drops a ball once it has landed (it may bounce), as the paper does: its
# centre below 0.11 m, the ball's radius (0.1 m, touching the floor) plus 3 noise stds;
# d_m = 0.5 as the paper uses here. The run goes on after the goal until every ball is down.
# Run:   sewb run diagrams/exp2_flying_balls.yaml --seed 3
#        sewb bench diagrams/exp2_flying_balls.yaml --controllers sewb,neo --trials 100
name: exp2_flying_balls
random_seed: 0
time_limit_s: 12.0
start:
  # base pose that puts the EE of the carrying posture near (-1.5, -1.5, 1.1)
  x_range: [-2.05, -1.75]
  y_range: [-1.65, -1.35]
  yaw_range: [-0.4, 0.4]
task:
  targets:
  - [-1.5, -1.5, 1.1]
  - [2.6, 0.4, 0.8]
  tolerance_m: 0.05
  hold_last: true
obstacles:
- name: ball_start  # at the robot while it sets off
  radius: 0.1
  kind: airborne
  motion: !ThrowAtRobot
    launch_time_range_s: [1.0, 2.5]
    offset: {low: [-0.15, -0.15, -0.3], high: [0.15, 0.15, 0.1]}
    speed_range: [1.5, 2.0]
    approach_yaw_deg: [0.0, 360.0]
    descent_deg: [0.0, 30.0]
    flight_time_range_s: [0.3, 0.5]
    lead: true
    min_clearance_m: 0.6
    min_launch_height_m: 0.3
- name: ball_middle  # at the robot half way
  radius: 0.1
  kind: airborne
  motion: !ThrowAtRobot
    launch_time_range_s: [2.5, 4.5]
    offset: {low: [-0.15, -0.15, -0.3], high: [0.15, 0.15, 0.1]}
    speed_range: [1.5, 2.0]
    approach_yaw_deg: [0.0, 360.0]
    descent_deg: [0.0, 30.0]
    flight_time_range_s: [0.3, 0.5]
    lead: true
    min_clearance_m: 0.6
    min_launch_height_m: 0.3
- name: ball_goal  # at the robot as it arrives at the goal
  radius: 0.1
  kind: airborne
  motion: !ThrowAtRobot
    launch_time_range_s: [5.0, 7.0]
    offset: {low: [-0.15, -0.15, -0.3], high: [0.15, 0.15, 0.1]}
    speed_range: [1.5, 2.0]
    approach_yaw_deg: [0.0, 360.0]
    descent_deg: [0.0, 30.0]
    flight_time_range_s: [0.3, 0.5]
    lead: true
    min_clearance_m: 0.6
    min_launch_height_m: 0.3
- name: ball_late  # at the robot holding the goal
  radius: 0.1
  kind: airborne
  motion: !ThrowAtRobot
    launch_time_range_s: [7.5, 9.0]
    offset: {low: [-0.15, -0.15, -0.3], high: [0.15, 0.15, 0.1]}
    speed_range: [1.5, 2.0]
    approach_yaw_deg: [0.0, 360.0]
    descent_deg: [0.0, 30.0]
    flight_time_range_s: [0.3, 0.5]
    lead: true
    min_clearance_m: 0.6
    min_launch_height_m: 0.3
static_obstacles:
# railings along both sides of the hall
- !Box
  name: railing_south
  center: [0.5, -3.2, 0.5]
  size: [9.0, 0.06, 1.0]
- !Box
  name: railing_north
  center: [0.5, 2.6, 0.5]
  size: [9.0, 0.06, 1.0]
# ground obstacles near the route
- !Cylinder
  name: bollard
  center_xy: [0.3, -1.3]
  radius: 0.25
  height: 0.6
- !Box
  name: crate
  center: [1.4, 0.3, 0.3]
  size: [0.5, 0.5, 0.6]
- !Cylinder
  name: pillar
  center_xy: [-0.4, 0.6]
  radius: 0.3
  height: 2.0
- !Box
  name: cabinet
  center: [3.9, 0.6, 0.6]
  size: [0.4, 1.2, 1.2]
controller:
  d_m: 0.5
predictor:
  horizon_s: 0.25
  rate_hz: 100.0
  measurement_noise_m: 0.003
  process_noise: 50.0
  drop_below_height_m: 0.11  # the radius + 1 cm: landed (0.15 hid the last 5 cm of its fall)
driver:
  time_step_s: 0.002
  measurement_rate_hz: 100.0
  measurement_noise_m: 0.003
