//! The latency histogram figure of `ndap bench latency`, as SVG (plotters;
//! no font files needed).
//!
//! All series use the same log-linear buckets (`ndap_rt::stats`), so they
//! are drawn as densities (fraction of samples per µs of bucket width) on
//! log–log axes: the body and the tail of each distribution are both
//! visible, and distributions with different sample counts compare directly.

use anyhow::{Result, anyhow, bail};
use ndap_rt::stats::Histogram;
use plotters::prelude::*;
use std::path::Path;

/// Width of the bucket whose largest value is `upper` (ns): 1 ns below 16,
/// then 1/16 of the bucket's power of two.
fn bucket_width_ns(upper: u64) -> u64 {
    if upper < 16 {
        1
    } else {
        1 << (63 - upper.leading_zeros() - 4)
    }
}

/// (bucket centre µs, fraction of samples per µs).
fn density(h: &Histogram) -> Vec<(f64, f64)> {
    let total = h.count().max(1) as f64;
    h.buckets()
        .map(|(upper, n)| {
            let w = bucket_width_ns(upper) as f64;
            let centre_us = (upper as f64 - w / 2.0 + 0.5) / 1e3;
            (centre_us, n as f64 / total / (w / 1e3))
        })
        .collect()
}

pub fn latency_histograms(path: &Path, title: &str, series: &[(String, Histogram)]) -> Result<()> {
    let series: Vec<_> = series.iter().filter(|(_, h)| h.count() > 0).collect();
    if series.is_empty() {
        bail!("nothing was measured, so there is no histogram to plot");
    }
    let curves: Vec<(String, Vec<(f64, f64)>)> = series
        .iter()
        .map(|(name, h)| (name.clone(), density(h)))
        .collect();
    let x_max = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.0))
        .fold(10.0f64, f64::max)
        * 1.5;
    let x_min = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.0))
        .fold(f64::MAX, f64::min)
        .clamp(0.01, 1.0);
    let y_min = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.1))
        .fold(f64::MAX, f64::min)
        .max(1e-12)
        * 0.5;
    let y_max = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.1))
        .fold(0.0f64, f64::max)
        .max(y_min * 10.0)
        * 2.0;
    let err = |e: &dyn std::fmt::Display| anyhow!("cannot draw {}: {e}", path.display());
    let root = SVGBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d((x_min..x_max).log_scale(), (y_min..y_max).log_scale())
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("latency (µs, log)")
        .y_desc("fraction of samples per µs (log)")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()
        .map_err(|e| err(&e))?;
    let palette = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(23, 190, 207),
    ];
    for (k, (name, points)) in curves.into_iter().enumerate() {
        let color = palette[k % palette.len()];
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 14, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.85))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bucket_widths_follow_the_histogram_layout() {
        let mut h = Histogram::new();
        for v in [5u64, 1000, 30_000, 1_000_000] {
            h.record(v);
        }
        let uppers: Vec<u64> = h.buckets().map(|b| b.0).collect();
        // Each recorded value lies within (upper − width, upper].
        for (v, u) in [5u64, 1000, 30_000, 1_000_000].iter().zip(&uppers) {
            assert!(*v <= *u && *v > u - bucket_width_ns(*u), "{v} {u}");
        }
        // Densities integrate to 1 over the buckets.
        let sum: f64 = h
            .buckets()
            .map(|(u, n)| {
                n as f64 / h.count() as f64 / (bucket_width_ns(u) as f64 / 1e3)
                    * (bucket_width_ns(u) as f64 / 1e3)
            })
            .sum();
        assert!((sum - 1.0).abs() < 1e-12);
    }

    #[test]
    fn writes_an_svg() {
        let mut h = Histogram::new();
        for v in 0..1000u64 {
            h.record(20_000 + v * 37);
        }
        let path = std::env::temp_dir().join(format!("ndap-plot-{}.svg", std::process::id()));
        latency_histograms(&path, "test", &[("a".into(), h)]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("<svg") && text.contains("<polyline"));
        let _ = std::fs::remove_file(&path);
    }
}
