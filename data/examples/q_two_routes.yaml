# 1 robot, two rooms joined by two routes of 10 m: A (energy 1) and B (energy 2); 1 visit each,
# no faults and no noise, so every episode is 0 -> 1 -> 0 and the Q-values can be worked out by
# hand. With speed 0.5 m/s each move takes 20 s. The reward on arriving at a room that needs a
# visit is its idleness relative to the most idle room's (room 1 at 20 s: 20/20; room 0 at 40 s:
# 40/40, both 1) plus 0.5 x (1 - energy / 2), the dearest move costing 2: 1.25 via A, 1.0 via B.
# The observation is (room, entry hallway, room 0 needs a visit, room 1 needs a visit, most idle
# room that needs one + 1):
#   Q*((1,0,1,0,1), back via A) = 1.25,   Q*((1,0,1,0,1), back via B) = 1.0
#   Q*((0,0,1,1,1), via A) = 1.25 + 0.7 x 1.25 = 2.125,   Q*((0,0,1,1,1), via B) = 1.0 + 0.7 x 1.25 = 1.875
name: q_two_routes
rooms:
  - {id: 0, name: dock, x: 0.0, y: 0.0}
  - {id: 1, name: lab, x: 10.0, y: 0.0}
routes:
  - {from: 0, to: 1, via: A, length: 10.0, energy: 1.0}
  - {from: 0, to: 1, via: B, length: 10.0, energy: 2.0}
robots: {count: 1, start: 0, battery: 100.0}
mission: {visits: 1}
faults: {navigation_per_metre: 0.0, damage_per_risk: 1.0}
constraints: {c1_finished: 0.8, c2_battery: 0.35, c3_risk: 0.2}
simulator: {speed: 0.5, travel_sigma: 0.0, energy_mean_fraction: 1.0, energy_sigma: 0.0, exposure_sigma: 0.0, time_limit: 3600.0}
