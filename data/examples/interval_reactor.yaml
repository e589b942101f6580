# 1 robot, a dock and a radioactive room joined by hallway A, 1 visit each: the plan is 0 -> 1 -> 0.
# Nominal (the numbers below): each 10 m move faults with 10 x 0.001 = 0.01; the pass A->A has
# risk 0.1 and damages with 1.0 x 0.1 = 0.1, so leaving the reactor fails with 0.01 + 0.1 = 0.11:
#   P(finished) = 0.99 x 0.89 = 0.8811, E[risk] = 0.99 x 0.1 = 0.099 (risk is charged on leaving,
#   whatever the outcome), E[energy] = 1 + 0.99 x 1 = 1.99.
#
# Robust, over the intervals of interval_reactor.cal.json (fault of either move in [0.005, 0.02],
# damage of the pass in [0.05, 0.15], mean risk of the pass at most 0.12):
#   failure interval of 0 -> 1: [0.005, 0.02];
#   failure interval of 1 -> 0: [1 - (1 - 0.005)(1 - 0.05), 0.02 + 0.15] = [0.05475, 0.17].
#   Robust P(finished) (nature maximises failures) = (1 - 0.02)(1 - 0.17) = 0.98 x 0.83 = 0.8134;
#     its best case (nature helps) = 0.995 x 0.94525 = 0.94052375.
#   Robust E[risk] (nature minimises the failure before the pass) = 0.995 x 0.12 = 0.1194;
#     on the pessimistic point model (every failure at its upper end) only 0.98 x 0.12 = 0.1176,
#     so the point model is the worst case for P(finished) but not for risk.
#   Robust E[energy] = 1 + 0.995 x 1 = 1.995. Battery on every run: 2 (both moves, worst case).
# With C3 = 0.119 the nominal and point models meet it (0.099, 0.1176) and the robust problem
# does not (0.1194 is the best robust risk: there is only one plan).
name: interval_reactor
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
faults: {navigation_per_metre: 0.001, damage_per_risk: 1.0}
constraints: {c1_finished: 0.8, c2_battery: 0.35, c3_risk: 0.2}
