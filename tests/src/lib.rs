//! End-to-end tests of the service live in `tests/`; this library is empty.
