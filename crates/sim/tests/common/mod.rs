//! What the ALOHA test files share.

use bridgevla_sim::aloha::AssetDir;

/// The wheel's assets, or `None` after saying why the calling test skips.
pub fn assets(test: &str) -> Option<AssetDir> {
    let dir = AssetDir::locate();
    if dir.present() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED {test}: the gym-aloha assets are not at {} (run scripts/setup_aloha.sh or set BRIDGEVLA_ALOHA_DIR)",
            dir.path().display()
        );
        None
    }
}
