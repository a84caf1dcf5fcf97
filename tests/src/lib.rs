//! End-to-end test support for fahex (process and port management for tests that run the real
//! binaries).
