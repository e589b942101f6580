# 1 robot; the radioactive room 1 is the junction between rooms 0 and 2. With no faults and no
# risk, the robot can shuttle 0 -> 1 -> 0 -> 1 ... for ever once room 0 is done: a cycle that a
# mask must not allow (its Rmax of energy is infinite). By hand the cheapest plan is
# 0 -> 1 -> 2 -> 1 -> 0: energy 4, P(finished) 1.
name: junction
rooms:
  - {id: 0, name: dock, x: 0.0, y: 0.0}
  - id: 1
    name: reactor
    x: 5.0
    y: 0.0
    radioactive: true
    exposure:
      - {entry: A, exit: A, time: 30, risk: 0.0}
      - {entry: A, exit: D, time: 30, risk: 0.0}
      - {entry: D, exit: A, time: 30, risk: 0.0}
      - {entry: D, exit: D, time: 30, risk: 0.0}
  - {id: 2, name: store, x: 10.0, y: 0.0}
routes:
  - {from: 0, to: 1, via: A, length: 5.0, energy: 1.0}
  - {from: 1, to: 2, via: D, length: 5.0, energy: 1.0}
robots: {count: 1, start: 0, battery: 10.0}
mission: {visits: 1}
faults: {navigation_per_metre: 0.0, damage_per_risk: 1.0}
constraints: {c1_finished: 0.9, c2_battery: 0.35, c3_risk: 0.2}
