//! SVG plots: the latency distribution of each transport, and p50 / p99 against `n`.

use std::path::Path;

use plotters::prelude::*;
use thiserror::Error;

use crate::report::Summary;
use crate::suite::{Measurement, us};

#[derive(Debug, Error)]
#[error("cannot draw {path}: {message}")]
pub struct PlotError {
    pub path: String,
    pub message: String,
}

fn err(path: &Path) -> impl Fn(String) -> PlotError + '_ {
    move |message| PlotError {
        path: path.display().to_string(),
        message,
    }
}

const COLORS: [RGBColor; 6] = [
    RGBColor(0x1f, 0x77, 0xb4),
    RGBColor(0xd6, 0x27, 0x28),
    RGBColor(0x2c, 0xa0, 0x2c),
    RGBColor(0x7f, 0x7f, 0x7f),
    RGBColor(0xff, 0x7f, 0x0e),
    RGBColor(0x94, 0x67, 0xbd),
];

/// A fixed colour per transport name, the same in every plot.
fn color_of(name: &str) -> RGBColor {
    if name == "iceoryx2-before" {
        // The runtime's colour, lighter.
        return RGBColor(0x9e, 0xc7, 0xe6);
    }
    let i = crate::transports::NAMES
        .iter()
        .filter(|n| **n != "iceoryx2-before")
        .position(|n| *n == name)
        .unwrap_or(COLORS.len() - 1);
    COLORS[i % COLORS.len()]
}

/// The tail distribution of cycle times: for each latency `x`, the fraction of ticks slower
/// than `x` (log-log, so that p99 and p99.9 are visible).
pub fn latency_distribution(path: &Path, title: &str, ms: &[Measurement]) -> Result<(), PlotError> {
    let e = err(path);
    let series: Vec<(&str, Vec<(f64, f64)>)> = ms
        .iter()
        .filter(|m| m.has_data())
        .map(|m| {
            let total = m.cycle.len() as f64;
            let mut below = 0u64;
            let mut pts = Vec::new();
            for v in m.cycle.iter_recorded() {
                below += v.count_at_value();
                let above = 1.0 - below as f64 / total;
                if above > 0.0 {
                    pts.push((us(v.value_iterated_to()).max(0.1), above));
                }
            }
            (m.transport, pts)
        })
        .collect();
    let xs = series.iter().flat_map(|(_, p)| p.iter().map(|q| q.0));
    let (lo, hi) = xs.fold((f64::MAX, 0.0f64), |(lo, hi), x| (lo.min(x), hi.max(x)));
    let (lo, hi) = if lo <= hi {
        (pow10_below(lo), pow10_above(hi))
    } else {
        (1.0, 1e4)
    };
    let min_frac = ms
        .iter()
        .filter(|m| m.has_data())
        .map(|m| 1.0 / m.cycle.len() as f64)
        .fold(1.0f64, f64::min);
    let root = SVGBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(
            (lo..hi).log_scale(),
            (pow10_below(min_frac)..1.0f64).log_scale(),
        )
        .map_err(|x| e(x.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("cycle time, us (state sent -> last command in)")
        .x_label_formatter(&|x| fmt_axis(*x))
        .y_desc("fraction of ticks slower")
        .y_label_formatter(&|y| format!("{y:.0e}"))
        .draw()
        .map_err(|x| e(x.to_string()))?;
    for (name, pts) in &series {
        let c = color_of(name);
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(|x| e(x.to_string()))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|x| e(x.to_string()))?;
    root.present().map_err(|x| e(x.to_string()))
}

/// p50 (solid) and p99 (dashed) of every transport against `n` (log-log).
pub fn scale(path: &Path, title: &str, points: &[(usize, Vec<Summary>)]) -> Result<(), PlotError> {
    let e = err(path);
    let names: Vec<String> = points
        .first()
        .map(|(_, rows)| rows.iter().map(|r| r.transport.clone()).collect())
        .unwrap_or_default();
    let values = points
        .iter()
        .flat_map(|(_, rows)| rows.iter().flat_map(|r| [r.p50_us, r.p99_us]))
        .flatten();
    let (lo, hi) = values.fold((f64::MAX, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (lo, hi) = if lo <= hi {
        (pow10_below(lo.max(0.1)), pow10_above(hi))
    } else {
        (1.0, 1e4)
    };
    // x is log2(n), labelled with n itself.
    let log2 = |n: usize| (n.max(1) as f64).log2();
    let x_max = points.iter().map(|p| log2(p.0)).fold(1.0, f64::max);
    let x_min = points.iter().map(|p| log2(p.0)).fold(x_max, f64::min);
    let root = SVGBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let y_desc = "cycle time, us (solid p50, dashed p99)";
    let mut chart = log2_n_chart(&root, title, y_desc, (x_min, x_max), (lo, hi), &e)?;
    for name in &names {
        let c = color_of(name);
        let pick = |f: fn(&Summary) -> Option<f64>| -> Vec<(f64, f64)> {
            points
                .iter()
                .filter_map(|(n, rows)| {
                    let r = rows.iter().find(|r| &r.transport == name)?;
                    Some((log2(*n), f(r)?))
                })
                .collect()
        };
        let p50 = pick(|r| r.p50_us);
        let p99 = pick(|r| r.p99_us);
        chart
            .draw_series(LineSeries::new(p50.iter().copied(), c.stroke_width(2)))
            .map_err(|x| e(x.to_string()))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
        chart
            .draw_series(p50.iter().map(|&p| Circle::new(p, 3, c.filled())))
            .map_err(|x| e(x.to_string()))?;
        chart
            .draw_series(DashedLineSeries::new(
                p99.iter().copied(),
                6,
                4,
                c.stroke_width(2),
            ))
            .map_err(|x| e(x.to_string()))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|x| e(x.to_string()))?;
    root.present().map_err(|x| e(x.to_string()))
}

/// A chart of values against `n`: log2 `n` on x from `x_min` to `x_max` (labelled with `n`
/// itself), a log y from `lo` to `hi`, its mesh drawn.
fn log2_n_chart<'a, 'b>(
    root: &'a DrawingArea<SVGBackend<'b>, plotters::coord::Shift>,
    title: &str,
    y_desc: &str,
    (x_min, x_max): (f64, f64),
    (lo, hi): (f64, f64),
    e: &impl Fn(String) -> PlotError,
) -> Result<
    ChartContext<
        'a,
        SVGBackend<'b>,
        Cartesian2d<plotters::coord::types::RangedCoordf64, LogCoord<f64>>,
    >,
    PlotError,
> {
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(x_min - 0.3..x_max + 0.3, (lo..hi).log_scale())
        .map_err(|x| e(x.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("agents n")
        .y_desc(y_desc)
        .x_labels(((x_max - x_min) * 2.0 + 3.0) as usize)
        .x_label_formatter(&|x| {
            if (x - x.round()).abs() < 1e-6 {
                format!("{}", 2f64.powf(x.round()))
            } else {
                String::new()
            }
        })
        .y_label_formatter(&|y| fmt_axis(*y))
        .draw()
        .map_err(|x| e(x.to_string()))?;
    Ok(chart)
}

fn pow10_below(v: f64) -> f64 {
    10f64.powf(v.max(1e-12).log10().floor())
}

fn pow10_above(v: f64) -> f64 {
    let p = 10f64.powf(v.max(1e-12).log10().ceil());
    if p <= v { p * 10.0 } else { p }
}

fn fmt_axis(v: f64) -> String {
    if v >= 1.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// One value per `n` for each named series (log2 `n` on x, log y): startup time or memory
/// against `n`.
pub fn per_n(
    path: &Path,
    title: &str,
    y_desc: &str,
    series: &[(String, Vec<(usize, f64)>)],
) -> Result<(), PlotError> {
    let e = err(path);
    let values = series.iter().flat_map(|(_, pts)| pts.iter().map(|p| p.1));
    let (lo, hi) = values.fold((f64::MAX, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (lo, hi) = if lo <= hi {
        (pow10_below(lo.max(0.01)), pow10_above(hi))
    } else {
        (1.0, 1e4)
    };
    let log2 = |n: usize| (n.max(1) as f64).log2();
    let xs = || {
        series
            .iter()
            .flat_map(|(_, pts)| pts.iter().map(|p| log2(p.0)))
    };
    let x_max = xs().fold(1.0, f64::max);
    let x_min = xs().fold(x_max, f64::min);
    let root = SVGBackend::new(path, (900, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let mut chart = log2_n_chart(&root, title, y_desc, (x_min, x_max), (lo, hi), &e)?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        let pts: Vec<(f64, f64)> = pts.iter().map(|&(n, v)| (log2(n), v)).collect();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(|x| e(x.to_string()))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
            .map_err(|x| e(x.to_string()))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|x| e(x.to_string()))?;
    root.present().map_err(|x| e(x.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plot against n draws its log2 n axis labelled with n itself.
    #[test]
    fn a_plot_against_n_labels_its_axis_with_n() {
        let path = std::env::temp_dir().join(format!("per-n-{}.svg", std::process::id()));
        let series = vec![(
            "after".to_string(),
            vec![(8, 3.0), (64, 30.0), (1024, 500.0)],
        )];
        per_n(&path, "startup", "ms", &series).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        std::fs::remove_file(&path).ok();
        // plotters writes each text on a line of its own.
        let has_text = |t: &str| svg.lines().any(|l| l.trim() == t);
        for text in ["agents n", "8", "64", "1024", "after", "startup"] {
            assert!(has_text(text), "no `{text}` in {svg}");
        }
    }
}
