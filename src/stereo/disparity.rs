//! Disparity (placeholder).
