//! Plant-side hardware models (being written).
