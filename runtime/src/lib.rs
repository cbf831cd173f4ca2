//! Real-time runtime.
