//! Network relay core: seeded per-link delay, loss, bursts, reordering, duplication
