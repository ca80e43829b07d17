# expect-param: system.C
# expect-message: not observable
/**:
  ros__parameters:
    system:
      n: 3
      m: 1
      p: 3
      qa: 1
      qs: 1
      A: [0.5, 0.1, 0.0, 0.0, 0.4, 0.0, 0.0, 0.0, 0.3]
      B: [1.0, 0.5, 0.0]
      C: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
      E: [1.0, 0.5, 0.0]
      F: [0.0, 0.0, 1.0]
    topology:
      followers: 1
      adjacency: [0.0]
      pinning: [1.0]
    gains:
      K: [0.3, 0.1, 0.0]
      L: [0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.1]
      H: [0.1, 0.0, 0.0]
      M2: [0.0, 0.0, 0.1]
    initial:
      x: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
