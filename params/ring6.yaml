# A system of the kind issue 9 was found on: three states, one input, two
# outputs; six followers on a ring with a chord (1-4), followers 1 and 4
# pinned; a slowly rotating leader (A has eigenvalues exp(+-0.05 i) and
# 0.9, the third state driving the second); delays of 1..3 steps. Gains from `ftc design` (LQR and its dual on
# eq. (31)'s (Abar, Cbar), Q = I, R = I). Without the network the
# consensus radius would allow c up to about 1; over it `ftc check` finds
# the largest stable c and `auto` the best one (README, "Stability over
# the network").
/**:
  ros__parameters:
    name: ring6
    steps: 600
    sample_time: 0.01
    system:
      n: 3
      m: 1
      p: 2
      qa: 1
      qs: 1
      A: [0.99875, -0.049979, 0.0,
          0.049979, 0.99875, 0.05,
          0.0, 0.0, 0.9]
      B: [0.0, 0.5, 1.0]
      C: [1.0, 0.0, 0.0,
          0.0, 0.0, 1.0]
      E: [0.0, 0.5, 1.0]     # E = B: the input can fail
      F: [0.0, 1.0]          # the second sensor can fail
    topology:
      followers: 6
      adjacency: [0.0, 1.0, 0.0, 1.0, 0.0, 1.0,
                  1.0, 0.0, 1.0, 0.0, 0.0, 0.0,
                  0.0, 1.0, 0.0, 1.0, 0.0, 0.0,
                  1.0, 0.0, 1.0, 0.0, 1.0, 0.0,
                  0.0, 0.0, 0.0, 1.0, 0.0, 1.0,
                  1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
      pinning: [1.0, 0.0, 0.0, 1.0, 0.0, 0.0]
    gains:
      K: [-0.406817, 0.700190, 0.333309]
      Lbar: [0.893622, 0.000000,      # L (3 rows)
             -4.076914, 0.016667,
             -3.608074, 0.300000,
             -0.537856, 0.000000,     # H
             3.608074, -0.300000]     # M2
      coupling: auto
    trigger:
      law: predictive
      mu: 0.05
      sigma0: 0.5
      eps: 0.02
    network:
      tau_bar: 3
      delay: uniform
      seed: 7
    control:
      feedforward: true
    initial:
      x: [1.0, 0.0, 0.0,
          -1.0, 2.0, 0.5,
          2.0, -1.0, 0.0,
          0.0, 3.0, -1.0,
          -2.0, -2.0, 1.0,
          3.0, 1.0, 0.0,
          0.5, -3.0, 2.0]
    faults:
      follower2_actuator:
        agent: 2
        kind: actuator
        shape: step
        onset: 200
        amplitude: 0.5
      follower5_sensor:
        agent: 5
        kind: sensor
        shape: ramp
        onset: 300
        amplitude: 0.002
