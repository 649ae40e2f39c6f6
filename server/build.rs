//! Rebuilds the crate when a migration is added: `sqlx::migrate!` embeds
//! `migrations/` at compile time, and Cargo reruns a macro only when a file
//! it already knows changes, not when a new one appears (sqlx's docs
//! recommend this build script).
fn main() {
    println!("cargo:rerun-if-changed=../migrations");
}
