# 1 robot, 2 rooms, 1 visit each. By hand: the only plan is 0 -> 1 -> 0.
# Each move (10 m) faults with probability 10 x 0.001 = 0.01, so
#   Pmax(F finished) = 0.99^2 = 0.9801, Rmin(energy) = 2 + 0.99 x 2 = 3.98,
#   states: start, in room 1, finished, and failed from each of the first two = 5.
name: one_robot_two_rooms
rooms:
  - {id: 0, name: dock, x: 0.0, y: 0.0}
  - {id: 1, name: lab, x: 10.0, y: 0.0}
routes:
  - {from: 0, to: 1, via: X, length: 10.0, energy: 2.0}
robots: {count: 1, start: 0, battery: 10.0}
mission: {visits: 1}
faults: {navigation_per_metre: 0.001, damage_per_risk: 1.0}
constraints: {c1_finished: 0.9, c2_battery: 0.35, c3_risk: 0.2}
