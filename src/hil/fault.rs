//! Fault plan (being written).
