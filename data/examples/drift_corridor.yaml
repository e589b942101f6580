# 1 robot, three rooms in a row (dock 0 - 1 - 2), 2 visits each: a mission of at least 6 moves
# of 10 m. Faults are frequent (10 x 0.005 = 0.05 per move) so that a drifted world shows
# quickly: the conformance tests run this simulator with simulator.fault_factor 3 (0.15 per
# move) against a calibration of this one, and the monitor must flag it within 50 episodes.
name: drift_corridor
rooms:
  - {id: 0, name: dock, x: 0.0, y: 0.0}
  - {id: 1, name: hall, x: 10.0, y: 0.0}
  - {id: 2, name: store, x: 20.0, y: 0.0}
routes:
  - {from: 0, to: 1, via: X, length: 10.0, energy: 1.0}
  - {from: 1, to: 2, via: Y, length: 10.0, energy: 1.0}
robots: {count: 1, start: 0, battery: 40.0}
mission: {visits: 2}
faults: {navigation_per_metre: 0.005, damage_per_risk: 1.0}
constraints: {c1_finished: 0.5, c2_battery: 0.35, c3_risk: 0.2}
