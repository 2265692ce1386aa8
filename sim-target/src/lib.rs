//! sim-target (to be built).
