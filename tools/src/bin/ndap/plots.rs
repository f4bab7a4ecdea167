//! The evaluation's figures, as SVG (plotters, no font files needed):
//! success by method, the map of initial poses coloured by outcome (the
//! paper's Fig. 3/4 view), and data efficiency (the paper's Fig. 5).

use anyhow::{Context, Result, anyhow};
use ndap_models::region::SupportRegion;
use ndap_rt::task::pusht::TABLE_SIZE;
use ndap_tools::lockstep::EpisodeResult;
use plotters::prelude::*;
use std::path::Path;

use crate::summary::EvalSummary;

const SUCCESS: RGBColor = RGBColor(0x2c, 0xa0, 0x2c);
const ENTERED_R: RGBColor = RGBColor(0xff, 0x9f, 0x1c);
const FAILURE: RGBColor = RGBColor(0xd6, 0x27, 0x28);
const COVERAGE: RGBColor = RGBColor(0x9e, 0xc5, 0xe8);
const REGION: RGBColor = RGBColor(0x1f, 0x77, 0xb4);

fn plot_err<E: std::fmt::Debug>(path: &Path) -> impl FnOnce(E) -> anyhow::Error + '_ {
    move |e| anyhow!("cannot draw {}: {e:?}", path.display())
}

/// One bar pair per row: the success rate, and the mean maximum coverage
/// behind it (how close the failures came).
pub fn success_by_method(rows: &[EvalSummary], title: &str, path: &Path) -> Result<()> {
    let err = || plot_err(path);
    let root = SVGBackend::new(path, (160 + 130 * rows.len() as u32, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(err())?;
    let n = rows.len() as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-0.5..n - 0.5, 0.0..1.0)
        .map_err(err())?;
    let label_of = |x: &f64| {
        let i = x.round();
        if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < rows.len() {
            rows[i as usize].label.clone()
        } else {
            String::new()
        }
    };
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(rows.len().max(1) * 2 + 1)
        .x_label_formatter(&label_of)
        .y_desc("fraction of episodes")
        .draw()
        .map_err(err())?;
    let bars = |offset: f64, value: &dyn Fn(&EvalSummary) -> f64, color: RGBColor| {
        rows.iter()
            .enumerate()
            .map(move |(i, r)| {
                let x = i as f64 + offset;
                Rectangle::new([(x - 0.17, 0.0), (x + 0.17, value(r))], color.filled())
            })
            .collect::<Vec<_>>()
    };
    chart
        .draw_series(bars(-0.18, &|r| r.success_rate, SUCCESS))
        .map_err(err())?
        .label("success rate")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], SUCCESS.filled()));
    chart
        .draw_series(bars(0.18, &|r| r.mean_max_coverage, COVERAGE))
        .map_err(err())?
        .label("mean max coverage")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], COVERAGE.filled()));
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(err())?;
    root.present().map_err(err())?;
    Ok(())
}

/// Initial block poses on the table, a dot per episode with a tick for its
/// angle: green success, orange entered R but failed, red neither. R's
/// projection on the table is outlined when known.
pub fn initial_pose_map(
    episodes: &[EpisodeResult],
    region: Option<&SupportRegion>,
    title: &str,
    path: &Path,
) -> Result<()> {
    let err = || plot_err(path);
    let root = SVGBackend::new(path, (560, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err())?;
    let side = TABLE_SIZE * 1e3;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..side, 0.0..side)
        .map_err(err())?;
    chart
        .configure_mesh()
        .max_light_lines(1)
        .x_desc("block x (mm)")
        .y_desc("block y (mm)")
        .draw()
        .map_err(err())?;
    if let Some(r) = region {
        let mut hull = convex_hull(r.xy_mm().collect());
        if let Some(&first) = hull.first() {
            hull.push(first);
            chart
                .draw_series(std::iter::once(PathElement::new(
                    hull.iter().map(|p| (p[0], p[1])).collect::<Vec<_>>(),
                    REGION.stroke_width(2),
                )))
                .map_err(err())?
                .label("support region R (x, y)")
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 12, y)], REGION.stroke_width(2))
                });
        }
        let c = r.center();
        chart
            .draw_series(std::iter::once(Cross::new(
                (c.x * 1e3, c.y * 1e3),
                6,
                REGION.stroke_width(2),
            )))
            .map_err(err())?;
    }
    type Class = (&'static str, RGBColor, fn(&EpisodeResult) -> bool);
    let classes: [Class; 3] = [
        ("success", SUCCESS, |e| e.success),
        ("entered R, failed", ENTERED_R, |e| {
            !e.success && e.entered_region_s.is_some()
        }),
        ("failure", FAILURE, |e| {
            !e.success && e.entered_region_s.is_none()
        }),
    ];
    for (name, color, member) in classes {
        let members: Vec<&EpisodeResult> = episodes.iter().filter(|e| member(e)).collect();
        if members.is_empty() {
            continue;
        }
        chart
            .draw_series(members.iter().map(|e| {
                let [x, y, theta_deg] = e.initial_block;
                let t = theta_deg.to_radians();
                // Screen y grows downwards: the tick's y offset is negated.
                let tick = ((12.0 * t.cos()) as i32, (-12.0 * t.sin()) as i32);
                EmptyElement::at((x, y))
                    + Circle::new((0, 0), 4, color.filled())
                    + PathElement::new(vec![(0, 0), tick], color.stroke_width(1))
            }))
            .map_err(err())?
            .label(format!("{name} ({})", members.len()))
            .legend(move |(x, y)| Circle::new((x + 5, y), 4, color.filled()));
    }
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.85))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(err())?;
    root.present().map_err(err())?;
    Ok(())
}

/// One efficiency curve: success (and mean max coverage) against the number
/// of demonstrations.
pub struct EfficiencyCurve<'a> {
    pub method: &'a str,
    /// (demonstrations, success rate, mean max coverage)
    pub points: Vec<(usize, f64, f64)>,
}

/// Success against the number of demonstrations, log-scaled, one solid line
/// per method and a dashed line for its mean max coverage.
pub fn data_efficiency(curves: &[EfficiencyCurve], title: &str, path: &Path) -> Result<()> {
    let err = || plot_err(path);
    let root = SVGBackend::new(path, (620, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(err())?;
    let max_n = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.0))
        .max()
        .unwrap_or(30)
        .max(2) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d((0.8..max_n * 1.25).log_scale(), 0.0..1.0)
        .map_err(err())?;
    chart
        .configure_mesh()
        .x_desc("demonstrations")
        .y_desc("fraction of episodes")
        .draw()
        .map_err(err())?;
    let palette = [REGION, FAILURE, SUCCESS, ENTERED_R];
    for (k, c) in curves.iter().enumerate() {
        let color = palette[k % palette.len()];
        let xs = |f: fn(&(usize, f64, f64)) -> f64| {
            c.points
                .iter()
                .map(move |p| (p.0 as f64, f(p)))
                .collect::<Vec<_>>()
        };
        chart
            .draw_series(LineSeries::new(xs(|p| p.1), color.stroke_width(2)))
            .map_err(err())?
            .label(format!("{} success", c.method))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 12, y)], color.stroke_width(2))
            });
        chart
            .draw_series(
                xs(|p| p.1)
                    .into_iter()
                    .map(|p| Circle::new(p, 4, color.filled())),
            )
            .map_err(err())?;
        chart
            .draw_series(DashedLineSeries::new(
                xs(|p| p.2),
                6,
                4,
                color.stroke_width(1),
            ))
            .map_err(err())?
            .label(format!("{} mean max coverage", c.method))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 12, y)], color.stroke_width(1))
            });
    }
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.85))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(err())?;
    root.present().map_err(err())?;
    Ok(())
}

/// Andrew's monotone chain: the hull of R's (x, y) projection, counter-
/// clockwise (R itself is a hull in (x, y, θ); its shadow on the table is
/// the hull of the points' shadows).
fn convex_hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Writes `path`'s parent directory if needed.
pub fn ensure_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_a_square_with_an_inside_point_is_the_square() {
        let h = convex_hull(vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [0.5, 0.5],
            [1.0, 1.0],
            [0.0, 1.0],
        ]);
        assert_eq!(h.len(), 4);
        assert!(!h.contains(&[0.5, 0.5]));
        // Counter-clockwise: positive signed area.
        let area: f64 = (0..h.len())
            .map(|i| {
                let (a, b) = (h[i], h[(i + 1) % h.len()]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum();
        assert!((area / 2.0 - 1.0).abs() < 1e-12, "area {area}");
    }
}
