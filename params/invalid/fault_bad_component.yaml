# expect-param: faults.leader_actuator.component
# expect-message: out of range
/**:
  ros__parameters:
    name: paper
    description: "Section 4 of the paper as printed, trigger law `paper`, eps = 0, no leader feed-forward"
    steps: 300
    sample_time: 0.01
    system:
      n: 2
      m: 1
      p: 2
      qa: 1
      qs: 1
      A: [0.2, 0.3, 0.6, 0.5]
      B: [0.1, 0.9]
      C: [0.1, 0.8, 0.0, 0.2]
      E: [0.1, 0.9]
      F: [0.0, 1.0]
    topology:
      followers: 4
      laplacian: [2.0, -1.0, -1.0, 0.0,
                  -1.0, 3.0, -1.0, -1.0,
                  -1.0, -1.0, 2.0, 0.0,
                  0.0, -1.0, 0.0, 1.0]
      pinning: [1.0, 0.0, 0.0, 0.0]
    gains:
      K: [1.1429, -0.2381]
      Lbar: [0.4425, -0.1571,
             1.1037, -1.6055,
             0.6001, -1.1049,
             -0.2232, 0.0939]
      coupling: auto
    trigger:
      law: paper
      lambda: 1.0
      mu: 1.0
      h: 1.0
      sigma0: 0.5
      eps: 0.0
    network:
      tau_bar: 3
      delay: uniform
      loss: 0.0
      seed: 1
    control:
      feedforward: false
      prediction: true
      delay_compensation: true
      ftc: true
    initial:
      x: [1.0, 1.0,
          -1.0, 2.0,
          -1.0, 3.0,
          2.0, -1.0,
          3.0, -1.0]
    faults:
      leader_actuator:
        agent: 0
        kind: actuator
        component: 3
        shape: step
        onset: 100
        amplitude: 1.0
      follower1_sensor:
        agent: 1
        kind: sensor
        component: 0
        shape: sine
        onset: 120
        amplitude: 1.0
        frequency: 0.2
      follower2_sensor:
        agent: 2
        kind: sensor
        component: 0
        shape: ramp
        onset: 60
        amplitude: 0.005
