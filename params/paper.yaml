# The paper's example (section 4), literally, with docs/model.md's choices for
# what the paper leaves open. Run it: `ftc sim params/paper.yaml --out out/paper`.
/**:
  ros__parameters:
    name: paper
    description: "Section 4 of the paper as printed, trigger law `paper`, eps = 0, no leader feed-forward"
    steps: 300                 # not in the paper: 300 steps covers every fault onset
    sample_time: 0.01          # seconds per step on /clock and in stamps (not in the paper)
    system:
      n: 2
      m: 1
      p: 2
      qa: 1
      qs: 1
      A: [0.2, 0.3, 0.6, 0.5]
      B: [0.1, 0.9]
      C: [0.1, 0.8, 0.0, 0.2]
      E: [0.1, 0.9]            # E = B
      F: [0.0, 1.0]
    topology:
      followers: 4
      laplacian: [2.0, -1.0, -1.0, 0.0,
                  -1.0, 3.0, -1.0, -1.0,
                  -1.0, -1.0, 2.0, 0.0,
                  0.0, -1.0, 0.0, 1.0]
      pinning: [1.0, 0.0, 0.0, 0.0]   # not in the paper: the leader pins follower 1
    gains:
      K: [1.1429, -0.2381]            # eig(A - B K) = 0.4 +- 0.2j
      Lbar: [0.4425, -0.1571,         # rows: L (2 rows), H, M2
             1.1037, -1.6055,
             0.6001, -1.1049,
             -0.2232, 0.0939]
      coupling: auto                  # not in the paper: c = 1 diverges (see paper_as_printed.yaml)
    trigger:
      law: paper
      lambda: 1.0
      mu: 1.0
      h: 1.0                          # not in the paper: Euler step of eq. (12)
      sigma0: 0.5                     # not in the paper
      eps: 0.0                        # the paper's law has no floor
    network:
      tau_bar: 3                      # not in the paper: Figure 3 shows small random integer delays
      delay: uniform
      loss: 0.0
      seed: 1
    control:
      feedforward: false
      prediction: true
      delay_compensation: true
      ftc: true
    initial:
      x: [1.0, 1.0,     # leader
          -1.0, 2.0,    # follower 1
          -1.0, 3.0,    # follower 2
          2.0, -1.0,    # follower 3
          3.0, -1.0]    # follower 4
    faults:
      leader_actuator:          # eq. (45)
        agent: 0
        kind: actuator
        component: 0
        shape: step
        onset: 100
        amplitude: 1.0
      follower1_sensor:         # eq. (46)
        agent: 1
        kind: sensor
        component: 0
        shape: sine
        onset: 120
        amplitude: 1.0
        frequency: 0.2
      follower2_sensor:         # eq. (47)
        agent: 2
        kind: sensor
        component: 0
        shape: ramp
        onset: 60
        amplitude: 0.005
