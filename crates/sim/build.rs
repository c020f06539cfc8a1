//! Embeds the MuJoCo library folder as an rpath in this crate's own tests and examples, so that
//! `cargo test -p bridgevla-sim` finds `libmujoco.so.3.17.0` without `LD_LIBRARY_PATH` (the `mujoco-rs`
//! build script already needs `MUJOCO_DYNAMIC_LINK_DIR` to link; see scripts/setup_mujoco.sh).
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        for target in ["tests", "examples"] {
            println!("cargo::rustc-link-arg-{target}=-Wl,-rpath,{dir}");
        }
    }
}
