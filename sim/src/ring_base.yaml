# Base of the benchmark ring (see ring.rs): the paper's agents and gains.
/**:
  ros__parameters:
    name: ring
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
    gains:
      K: [1.1429, -0.2381]
      Lbar: [0.4425, -0.1571, 1.1037, -1.6055, 0.6001, -1.1049, -0.2232, 0.0939]
      coupling: auto
    trigger:
      law: predictive
      sigma0: 0.5
      eps: 0.01
    network:
      tau_bar: 3
      delay: uniform
      seed: 7
    faults:
      leader_actuator:
        agent: 0
        kind: actuator
        shape: step
        onset: 100
      follower2_sensor:
        agent: 2
        kind: sensor
        shape: ramp
        onset: 60
        amplitude: 0.005
