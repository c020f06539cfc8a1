//! What the ALOHA test files share.

use bridgevla_sim::aloha::AssetDir;

/// The wheel's assets, or `None` after reporting why the calling test skips (an `aloha` skip in CI's
/// summary; a failure where `BRIDGEVLA_REQUIRE` names `aloha`, as `scripts/test.sh` does once the set-up
/// has installed them).
pub fn assets(test: &str) -> Option<AssetDir> {
    let dir = AssetDir::locate();
    if dir.present() {
        return Some(dir);
    }
    let reason = format!(
        "the gym-aloha assets are not at {} (run scripts/setup_aloha.sh or set BRIDGEVLA_ALOHA_DIR)",
        dir.path().display()
    );
    bridgevla_model::testing::report_skip("aloha", test, &reason);
    None
}
