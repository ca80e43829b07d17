//! Agent core: plant with fault injection and the delay compensator
