# The paper's system and faults, run the way the suite recommends: the
# predictive trigger law (receivers and sender predict with the nominal
# model, eqs. 35-36), an absolute floor eps, a smaller error gain mu so the
# adaptive threshold cannot outgrow the error (the stall of the paper's
# law, docs/model.md), leader feed-forward, and random delays of 1..3 steps.
/**:
  ros__parameters:
    name: paper_tuned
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
      Lbar: [0.4425, -0.1571, 1.1037, -1.6055, 0.6001, -1.1049, -0.2232, 0.0939]
      coupling: auto
    trigger:
      law: predictive
      lambda: 1.0
      mu: 0.05                 # the paper: 1; with mu / lambda = 1 the threshold outgrows ||e|| once ||x_hat|| > 1
                               # (0.1 before c was certified over the network: with the smaller c = 0.195
                               # it leaves follower 2's ramp sensor fault silent with ||e|| just above eps
                               # for 50 steps in 3 of seeds 1..6; 0.05 in none)
      h: 1.0
      sigma0: 0.5
      eps: 0.02
    network:
      tau_bar: 3
      delay: uniform
      seed: 1
    control:
      feedforward: true        # followers add + B^+ E f_a_hat_0
      prediction: true
      delay_compensation: true
      ftc: true
    initial:
      x: [1.0, 1.0, -1.0, 2.0, -1.0, 3.0, 2.0, -1.0, 3.0, -1.0]
    faults:
      leader_actuator:
        agent: 0
        kind: actuator
        shape: step
        onset: 100
        amplitude: 1.0
      follower1_sensor:
        agent: 1
        kind: sensor
        shape: sine
        onset: 120
        amplitude: 1.0
        frequency: 0.2
      follower2_sensor:
        agent: 2
        kind: sensor
        shape: ramp
        onset: 60
        amplitude: 0.005
