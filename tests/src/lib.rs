//! Cross-crate integration and scenario tests; the tests live in `tests/tests/`.
