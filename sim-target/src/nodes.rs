//! CAN nodes (to be written).
