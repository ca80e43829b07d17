//! Observer core: state and fault estimator, adaptive event trigger
