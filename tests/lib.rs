//! Workspace-level validation tests live in `seed001.rs` (run by `cargo test --workspace`).
