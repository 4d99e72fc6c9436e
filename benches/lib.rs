//! The workspace's criterion benchmarks live in `benches/benches/`; this crate only hosts them.
