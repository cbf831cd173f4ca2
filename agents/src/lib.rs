#![forbid(unsafe_code)]
//! The leader-following controller.
