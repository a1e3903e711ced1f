//! End-to-end tests of the amcbf workspace (the tests live in `tests/tests/`).
