//! Loss curves from a metrics log become a PNG with one coloured line per component.

use bridgevla_train::metrics::MetricsLog;
use bridgevla_train::plots::{plot_series, series_color, series_from_metrics};

#[test]
fn metrics_become_a_loss_plot() {
    let dir = tempfile::tempdir().unwrap();
    let log_path = dir.path().join("metrics.jsonl");
    let mut log = MetricsLog::open(&log_path, None).unwrap();
    for step in 1..=50u64 {
        let s = step as f64;
        log.write(step, &[("loss/wrist3d", 1.0 / s), ("loss/eef6d", 2.0 / s.sqrt())])
            .unwrap();
    }
    drop(log);
    let lines = MetricsLog::read(&log_path).unwrap();
    let series = series_from_metrics(&lines, &["loss/wrist3d", "loss/eef6d", "loss/gripper"]);
    assert_eq!(series.len(), 2, "a key that was never logged gives no series");
    assert_eq!(series[0].points.len(), 50);
    let png = dir.path().join("loss.png");
    plot_series(&series, "flow-matching loss", "loss", &png).unwrap();
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    // Both curves' colours appear in the image: decode the PNG and look for them.
    let pixels = png_decode(&bytes);
    for c in [series_color(0), series_color(1)] {
        assert!(
            pixels.chunks_exact(3).any(|p| p == c),
            "colour {c:?} missing from the plot"
        );
    }
}

fn png_decode(bytes: &[u8]) -> Vec<u8> {
    let img = image::load_from_memory(bytes).unwrap().to_rgb8();
    img.into_raw()
}
