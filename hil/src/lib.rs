//! hil (to be built).
