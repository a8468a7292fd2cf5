//! Batch calibration (placeholder module, filled below).
