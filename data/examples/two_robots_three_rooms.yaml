# 2 robots, 3 rooms in a triangle, 1 visit each, no faults. By hand: Pmax = 1 and
# Rmin(energy) = 6 (e.g. one robot 0 -> 1 -> 0 -> 2, costs 1 + 1 + 4; a robot cannot re-enter a
# visited room, so 0 -> 1 -> 2 -> 0 = 7 is dearer). Rmax(energy) = 9 (robot 1: 0 -> 2,
# robot 2: 0 -> 1, robot 1: 2 -> 0, costs 4 + 1 + 4).
name: two_robots_three_rooms
rooms:
  - {id: 0, name: dock, x: 0.0, y: 0.0}
  - {id: 1, name: lab, x: 4.0, y: 0.0}
  - {id: 2, name: store, x: 0.0, y: 8.0}
routes:
  - {from: 0, to: 1, via: X, length: 4.0, energy: 1.0}
  - {from: 1, to: 2, via: Y, length: 8.0, energy: 2.0}
  - {from: 0, to: 2, via: Z, length: 16.0, energy: 4.0}
robots: {count: 2, start: 0, battery: 10.0}
mission: {visits: 1}
faults: {navigation_per_metre: 0.0, damage_per_risk: 1.0}
constraints: {c1_finished: 0.9, c2_battery: 0.35, c3_risk: 0.2}
