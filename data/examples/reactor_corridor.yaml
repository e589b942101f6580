# 1 robot, a dock and a radioactive room joined by hallway A, 1 visit each, no navigation faults.
# By hand: the plan is 0 -> 1 -> 0; the pass A->A has risk 0.1 and damages with probability 0.1,
# so Pmax(F finished) = 1 - 0.1 = 0.9 exactly, Rmin(energy) = 1 + 1 = 2 (energy is charged on a
# move whatever its outcome) and Rmin(risk) = 0.1.
name: reactor_corridor
rooms:
  - {id: 0, name: dock, x: 0.0, y: 0.0}
  - id: 1
    name: reactor
    x: 10.0
    y: 0.0
    radioactive: true
    exposure:
      - {entry: A, exit: A, time: 40, risk: 0.1}
routes:
  - {from: 0, to: 1, via: A, length: 10.0, energy: 1.0}
robots: {count: 1, start: 0, battery: 10.0}
mission: {visits: 1}
faults: {navigation_per_metre: 0.0, damage_per_risk: 1.0}
constraints: {c1_finished: 0.8, c2_battery: 0.35, c3_risk: 0.2}
