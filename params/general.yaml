# A system the paper does not have, to show the code is general: three
# states, two inputs, three outputs, two actuator-fault and one
# sensor-fault channels; six followers on a ring with a chord, two of them
# pinned; actuator faults on followers, a sensor fault on the leader;
# 5% packet loss and delays of 1..4 steps. Gains from `ftc design`
# (LQR and its dual on eq. (31)'s (Abar, Cbar), Q = I, R = I).
/**:
  ros__parameters:
    name: general
    steps: 400
    sample_time: 0.01
    system:
      n: 3
      m: 2
      p: 3
      qa: 2
      qs: 1
      A: [0.9, 0.2, 0.0,
          -0.1, 0.8, 0.1,
          0.0, 0.1, 0.7]
      B: [1.0, 0.0,
          0.0, 0.5,
          0.2, 1.0]
      C: [1.0, 0.0, 0.0,
          0.0, 1.0, 0.0,
          0.0, 0.0, 1.0]
      E: [1.0, 0.0,            # E = B: both inputs can fail
          0.0, 0.5,
          0.2, 1.0]
      F: [0.0, 0.0, 1.0]       # the third sensor can fail
    topology:
      followers: 6
      adjacency: [0.0, 1.0, 0.0, 1.0, 0.0, 1.0,
                  1.0, 0.0, 1.0, 0.0, 0.0, 0.0,
                  0.0, 1.0, 0.0, 1.0, 0.0, 0.0,
                  1.0, 0.0, 1.0, 0.0, 1.0, 0.0,
                  0.0, 0.0, 0.0, 1.0, 0.0, 1.0,
                  1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
      pinning: [1.0, 0.0, 0.0, 0.5, 0.0, 0.0]
    gains:
      K: [0.537426, 0.096613, 0.031317,
          -0.086759, 0.310373, 0.351863]
      Lbar: [1.164454, 0.133006, 0.000000,      # L (3 rows)
             -0.057336, 0.948275, 0.033333,
             0.206987, 1.255909, 0.233333,
             0.430489, -0.021244, 0.000000,     # H (2 rows)
             0.009919, 0.497254, 0.000000,
             -0.206987, -1.255909, -0.233333]   # M2
      coupling: auto
    trigger:
      law: predictive
      mu: 0.1
      sigma0: 0.5
      eps: 0.02
    network:
      tau_bar: 4
      delay: uniform
      loss: 0.05
      seed: 3
    control:
      feedforward: true
    initial:
      x: [0.5, -0.5, 1.0,
          2.0, 0.0, -1.0,
          -2.0, 1.0, 0.5,
          1.0, 2.0, 2.0,
          0.0, -2.0, 1.0,
          -1.0, -1.0, -1.0,
          3.0, 1.0, 0.0]
    faults:
      leader_sensor:
        agent: 0
        kind: sensor
        shape: square
        onset: 200
        amplitude: 0.4
        period: 40
        duty: 0.5
      follower3_actuator:
        agent: 3
        kind: actuator
        component: 0
        shape: step
        onset: 80
        amplitude: 0.5
      follower5_actuator:
        agent: 5
        kind: actuator
        component: 1
        shape: sine
        onset: 150
        amplitude: 0.3
        frequency: 0.05
      follower2_sensor:
        agent: 2
        kind: sensor
        shape: ramp
        onset: 50
        end: 300
        amplitude: 0.01
      follower6_actuator:
        agent: 6
        kind: actuator
        component: 1
        shape: exponential
        onset: 120
        amplitude: -0.4
        tau: 15.0
