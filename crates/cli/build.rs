//! Embeds the MuJoCo library folder (scripts/setup_mujoco.sh) as an rpath in the `bridgevla` binary and its
//! tests, so that the installed binary runs without `LD_LIBRARY_PATH`.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg-bins=-Wl,-rpath,{dir}");
        println!("cargo::rustc-link-arg-tests=-Wl,-rpath,{dir}");
    }
}
