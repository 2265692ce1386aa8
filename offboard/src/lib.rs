//! offboard (to be built).
