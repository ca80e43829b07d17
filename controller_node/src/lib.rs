//! Controller core: consensus fault-tolerant control with prediction
