# 1 robot; a dock and a radioactive room joined by two hallways, 1 visit each, no navigation
# faults, damage probability = risk. A plan is a pair (entry, exit), with by hand:
#   A/A: energy 1 + 1 = 2, risk 0.2, P(finished) 0.8
#   A/B, B/A: energy 1 + 3 = 4, risk 0.1, P(finished) 0.9
#   B/B: energy 3 + 3 = 6, risk 0.0, P(finished) 1.0
# With C3 <= 0.15 the optimum mixes A/A and A/B half and half: energy 3; the best single plan
# is A/B (or B/A) at 4. The battery budget is (1 - 0.35) x 8 = 5.2, so B/B breaks C2 on every
# run although a mix with it can meet C2 in expectation.
name: two_hallways
rooms:
  - {id: 0, name: dock, x: 0.0, y: 0.0}
  - id: 1
    name: reactor
    x: 10.0
    y: 0.0
    radioactive: true
    exposure:
      - {entry: A, exit: A, time: 40, risk: 0.2}
      - {entry: A, exit: B, time: 30, risk: 0.1}
      - {entry: B, exit: A, time: 30, risk: 0.1}
      - {entry: B, exit: B, time: 20, risk: 0.0}
routes:
  - {from: 0, to: 1, via: A, length: 10.0, energy: 1.0}
  - {from: 0, to: 1, via: B, length: 30.0, energy: 3.0}
robots: {count: 1, start: 0, battery: 8.0}
mission: {visits: 1}
faults: {navigation_per_metre: 0.0, damage_per_risk: 1.0}
constraints: {c1_finished: 0.8, c2_battery: 0.35, c3_risk: 0.15}
