# The paper's map and bounds with a team of four robots (see nuclear_plant.yaml for every choice).
# The paper's domain (Riley et al., ICAART 2021): two robots patrol the six rooms of a nuclear plant.
#
# The paper's Figure 1 (the map) is not in its text, so this map is a reconstruction that agrees
# with every fact the text gives:
#   - room 3 has exactly six moves: to 0, to 1 west (hallway W), to 1 via hallway A,
#     to 4 via hallway A, to 4 via hallway B, and to 5;
#   - energy costs 0->1 = 3, 0->2 = 1.5 and 0->3 = 2 (the PRISM fragment);
#   - Table 1's exposure time and risk for each entry/exit pair of room 4 over hallways A and D.
# Everything else (positions, lengths, the other costs, hallway B, faults, battery) is our choice
# and is marked "choice" below.
name: nuclear_plant_4robots

rooms:
  - {id: 0, name: entrance, x: 0.0, y: 0.0}
  - {id: 1, name: control, x: 0.0, y: 12.0}
  - {id: 2, name: storage, x: -6.0, y: 0.0}
  - {id: 3, name: turbine, x: 8.0, y: 4.0}
  - id: 4
    name: reactor
    x: 16.0
    y: 9.0
    radioactive: true
    # Table 1 rows (A/A, A/D, D/D, D/A) are the paper's. They fit risk = (time - 18 s) / 400 s
    # exactly, so hallway B (named in the text, with no row) is given times on that same line.
    # choice: B is the short hallway that runs past the core: cheap in battery, slow inside
    # (its passes take 44-58 s), so it is the energy-saving, risk-costly way in.
    exposure:
      - {entry: A, exit: A, time: 30, risk: 0.03}
      - {entry: A, exit: D, time: 34, risk: 0.04}
      - {entry: D, exit: D, time: 46, risk: 0.07}
      - {entry: D, exit: A, time: 34, risk: 0.04}
      - {entry: B, exit: B, time: 58, risk: 0.10}   # choice
      - {entry: A, exit: B, time: 44, risk: 0.065}  # choice
      - {entry: B, exit: A, time: 44, risk: 0.065}  # choice
      - {entry: B, exit: D, time: 52, risk: 0.085}  # choice
      - {entry: D, exit: B, time: 52, risk: 0.085}  # choice
  - {id: 5, name: cooling, x: 16.0, y: 0.0}

# Routes are undirected. energy is the worst-case battery use of one traversal (the AMDP charges
# it); the simulator drains less on average (simulator.energy_mean_fraction).
routes:
  - {from: 0, to: 1, via: C, length: 12.0, energy: 3.0}    # paper
  - {from: 0, to: 2, via: E, length: 6.0, energy: 1.5}     # paper
  - {from: 0, to: 3, via: F, length: 8.0, energy: 2.0}     # paper
  - {from: 1, to: 2, via: G, length: 13.0, energy: 3.25}   # choice
  - {from: 1, to: 3, via: W, length: 11.0, energy: 2.75}   # choice: "travelling west"
  - {from: 1, to: 3, via: A, length: 14.0, energy: 3.5}    # choice
  - {from: 3, to: 4, via: A, length: 10.0, energy: 2.5}    # choice
  - {from: 3, to: 4, via: B, length: 4.0, energy: 1.0}     # choice: B is the short way in
  - {from: 3, to: 5, via: H, length: 24.0, energy: 6.0}    # choice: the long way round the reactor
  - {from: 4, to: 5, via: D, length: 7.0, energy: 1.75}    # choice: D is short but slow inside

robots:
  count: 4
  start: 0
  battery: 42.0        # choice, calibrated: see README, "Calibration"

mission:
  visits: 3

# choice: two independent causes of mission failure, so that C1 and C3 are different constraints.
# With damage probability equal to the risk and no other failure, expected risk = P(damaged) <=
# 1 - P(finished), so C1 >= 0.8 would imply C3 <= 0.2.
faults:
  navigation_per_metre: 0.0002   # a fault on a move of L metres has probability L * 0.0002
  damage_per_risk: 0.5           # a pass of risk r damages the robot with probability r / 2

constraints:           # the paper's Table 2
  c1_finished: 0.8
  c2_battery: 0.35
  c3_risk: 0.20

simulator:             # the lower-level world of stage 3; each line is a difference from the AMDP
  speed: 0.5                 # m/s
  travel_sigma: 0.15         # log-normal noise on travel time around length / speed
  energy_mean_fraction: 0.85 # mean battery use as a fraction of the AMDP's worst case
  energy_sigma: 0.08         # log-normal noise on that fraction, capped at the worst case
  exposure_sigma: 0.2        # log-normal noise on exposure time around Table 1's time
  time_limit: 3600.0         # seconds
  # What the abstraction leaves out: each changes the time a move or a visit takes, never its
  # battery, faults or exposure, so the verified bounds stay sound (learning/env.py, "Time only").
  # choice, every value below; chosen so that orders the mask allows differ in time.
  hallway_delay:             # seconds added to every traversal
    C: 20                    # the control room's security door: badge in, wait for it to close
    W: 45                    # "travelling west" between control and turbine floors takes a lift
  hallway_speed:             # m/s, replacing speed in that hallway
    G: 0.15                  # the storage corridor is cluttered: short and cheap, but slow
    H: 1.2                   # the service road round the reactor is open and straight: long but fast
  inspection:                # seconds of inspection on an arrival that serves a visit
    0: 10                    # entrance: a glance at the gate log
    1: 40                    # control: read every panel
    2: 20                    # storage: count the drums
    3: 30                    # turbine: listen to the bearings
    5: 30                    # cooling: check the pumps (the reactor's time inside is Table 1's)
  single_file: [F, E]        # the turbine hall and the store each have a single narrow door
