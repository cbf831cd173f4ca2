#![forbid(unsafe_code)]
//! The armada binary.
fn main() {}
