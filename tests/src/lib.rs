//! Helpers for the real-process tests in `tests/`.
