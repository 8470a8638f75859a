//! PNG plots: confusion matrices and training curves (plotters, with a bundled font so they
//! render the same on any machine).

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use plotters::style::FontStyle;

static FONT: Once = Once::new();

fn font() {
    FONT.call_once(|| {
        plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            include_bytes!("../assets/DejaVuSans.ttf"),
        )
        .map_err(|_| ())
        .expect("bundled font is valid");
    });
}

/// A 2 × 2 confusion matrix: rows are the truth (stable, unstable), columns the prediction.
pub fn confusion_png(path: &Path, title: &str, m: [[usize; 2]; 2]) -> Result<()> {
    font();
    let root = BitMapBackend::new(path, (520, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let total: usize = m.iter().flatten().sum::<usize>().max(1);
    root.draw(&Text::new(
        title.to_owned(),
        (16, 12),
        ("sans-serif", 20).into_font(),
    ))
    .map_err(|e| anyhow!("{e}"))?;
    let labels = ["stable", "unstable"];
    let (x0, y0, cell) = (150, 90, 170);
    for (r, row) in m.iter().enumerate() {
        for (c, &n) in row.iter().enumerate() {
            let frac = n as f64 / total as f64;
            let shade = (255.0 - 180.0 * (frac * 2.0).min(1.0)) as u8;
            let colour = if r == c {
                RGBColor(shade, 255, shade)
            } else {
                RGBColor(255, shade, shade)
            };
            let (cx, cy) = (x0 + c as i32 * cell, y0 + r as i32 * cell);
            root.draw(&Rectangle::new(
                [(cx, cy), (cx + cell, cy + cell)],
                colour.filled(),
            ))
            .map_err(|e| anyhow!("{e}"))?;
            root.draw(&Rectangle::new(
                [(cx, cy), (cx + cell, cy + cell)],
                BLACK.stroke_width(1),
            ))
            .map_err(|e| anyhow!("{e}"))?;
            root.draw(&Text::new(
                format!("{n}"),
                (cx + 20, cy + 55),
                ("sans-serif", 30).into_font(),
            ))
            .map_err(|e| anyhow!("{e}"))?;
            root.draw(&Text::new(
                format!("{:.1} %", 100.0 * frac),
                (cx + 20, cy + 100),
                ("sans-serif", 18).into_font(),
            ))
            .map_err(|e| anyhow!("{e}"))?;
        }
        root.draw(&Text::new(
            format!("true {}", labels[r]),
            (10, y0 + r as i32 * cell + 75),
            ("sans-serif", 16).into_font(),
        ))
        .map_err(|e| anyhow!("{e}"))?;
        root.draw(&Text::new(
            format!("said {}", labels[r]),
            (x0 + r as i32 * cell + 40, y0 - 25),
            ("sans-serif", 16).into_font(),
        ))
        .map_err(|e| anyhow!("{e}"))?;
    }
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}

/// Curves over epochs, one PNG: each series is (name, values per epoch).
pub fn curves_png(
    path: &Path,
    title: &str,
    y_label: &str,
    series: &[(&str, Vec<f64>)],
) -> Result<()> {
    font();
    let root = BitMapBackend::new(path, (720, 440)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let n = series.iter().map(|s| s.1.len()).max().unwrap_or(1).max(2);
    let lo = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .fold(f64::MAX, f64::min);
    let hi = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .fold(f64::MIN, f64::max);
    let (lo, hi) = if lo < hi {
        (lo, hi)
    } else {
        (lo - 0.5, lo + 0.5)
    };
    let pad = (hi - lo) * 0.08;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(1f64..n as f64, (lo - pad)..(hi + pad))
        .map_err(|e| anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("epoch")
        .y_desc(y_label)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    let colours = [BLUE, RED, GREEN, MAGENTA];
    for (k, (name, v)) in series.iter().enumerate() {
        let c = colours[k % colours.len()];
        chart
            .draw_series(LineSeries::new(
                v.iter().enumerate().map(|(i, y)| (i as f64 + 1.0, *y)),
                c.stroke_width(2),
            ))
            .map_err(|e| anyhow!("{e}"))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| anyhow!("{e}"))?;
    root.present().map_err(|e| anyhow!("{e}"))?;
    Ok(())
}
