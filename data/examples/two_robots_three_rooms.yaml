# 2 robots, 3 rooms in a triangle, 1 visit each, no faults. A robot may pass through a room whose
# visit is done (it counts nothing). By hand: Pmax = 1 and Rmin(energy) = 5: robot 1 goes
# 0 -> 1 -> 2 (visits 1 and 2, costs 1 + 2), robot 2 goes 0 -> 1 -> 0 (passes 1, visits 0,
# costs 1 + 1). Every other order is dearer: a robot that visits 0 by 1 -> 0 and then 2 from 0
# pays 1 + 1 + 4 = 6. Rmax(energy) is infinite: a robot can shuttle between finished rooms for
# ever, and nothing fails here, so some runs never end.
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
