//! Armada scenario wiring.
