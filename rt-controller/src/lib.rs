//! rt-controller (to be built).
