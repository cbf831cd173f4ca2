#![forbid(unsafe_code)]
//! Planar serial manipulator models.
