//! PNG plots of training curves (`plotters`, bitmap backend): one line per series, e.g. the per-component
//! flow-matching losses of the paper's training-loss figure. Text is drawn with DejaVu Sans from the system
//! (Debian's `fonts-dejavu-core`, installed by `scripts/setup.sh`).

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;
use serde_json::Value;
use thiserror::Error;

const FONT_PATHS: [&str; 2] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

#[derive(Debug, Error)]
pub enum PlotError {
    #[error("no font for plot labels: install fonts-dejavu-core (looked for {0:?})")]
    NoFont([&'static str; 2]),
    #[error("plotting {path}: {message}")]
    Draw { path: String, message: String },
}

/// One named curve of `(step, value)` points.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

fn register_font() -> Result<(), PlotError> {
    static FONT: OnceLock<bool> = OnceLock::new();
    let ok = *FONT.get_or_init(|| {
        let Some(bytes) = FONT_PATHS.iter().find_map(|p| std::fs::read(p).ok()) else {
            return false;
        };
        // plotters keeps a reference for the process's lifetime; the font is loaded once.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError::NoFont(FONT_PATHS))
    }
}

/// The colour of the i-th series, as RGB.
pub fn series_color(i: usize) -> [u8; 3] {
    let c = Palette99::pick(i).to_rgba();
    [c.0, c.1, c.2]
}

/// The series `keys` of a `metrics.jsonl` (as read by `MetricsLog::read`); lines without a key are skipped.
pub fn series_from_metrics(lines: &[Value], keys: &[&str]) -> Vec<Series> {
    keys.iter()
        .map(|k| Series {
            name: k.to_string(),
            points: lines
                .iter()
                .filter_map(|l| Some((l.get("step")?.as_f64()?, l.get(*k)?.as_f64()?)))
                .filter(|(_, v)| v.is_finite())
                .collect(),
        })
        .filter(|s| !s.points.is_empty())
        .collect()
}

/// Draws the series on one chart with a logarithmic y axis (losses span decades) into a PNG.
pub fn plot_series(series: &[Series], title: &str, y_label: &str, path: &Path) -> Result<(), PlotError> {
    register_font()?;
    let err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let all = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in all.filter(|p| p.1 > 0.0) {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.1, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = y0 * 10.0;
    }
    let root = BitMapBackend::new(path, (800, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, (y0 * 0.9..y1 * 1.1).log_scale())
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc(y_label)
        .draw()
        .map_err(|e| err(&e))?;
    for (i, s) in series.iter().enumerate() {
        let [r, g, b] = series_color(i);
        let color = RGBColor(r, g, b);
        let pts = s.points.iter().copied().filter(|p| p.1 > 0.0);
        chart
            .draw_series(LineSeries::new(pts, color.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}
