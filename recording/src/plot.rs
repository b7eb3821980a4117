//! `supervisor plot`: a picture of a trajectory log.
//!
//! Left: the agents' paths (one colour per agent, start marked), the final formation with its
//! interaction links and the `n` mirror lines of C_nv through the formation's centre, drawn at
//! equal x/y scale. Right: the symmetry residuals against time on a log scale, beside the
//! slope `-lambda_min` the theory predicts. A run with faults has each agent's held ticks
//! shaded there in its colour, and its kills, hangs, restarts and plant restarts marked on the
//! time axis: a plateau of the error then says why it is there.

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use clap::Args;
use formation::Law;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use thiserror::Error;

use crate::trajlog::{LogError, Trajectory, read_log};

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// Trajectory log written by `supervisor run --log` (JSON lines), or a recording
    /// (`.mcap`, by `run --record` or `run --log FILE.mcap`).
    #[arg(value_name = "LOG")]
    pub log: PathBuf,
    /// Image to write: `.svg` or `.png`, chosen by the extension.
    #[arg(long, short, value_name = "FILE")]
    pub out: PathBuf,
}

pub fn run(args: &PlotArgs) -> Result<(), PlotError> {
    plot_log(&args.log, &args.out)?;
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Why a plot could not be made.
#[derive(Debug, Error)]
pub enum PlotError {
    #[error(
        "{}: cannot tell the image format from the extension; use .svg or .png",
        path.display()
    )]
    Format { path: PathBuf },
    #[error(transparent)]
    Log(#[from] LogError),
    #[error(transparent)]
    Recording(#[from] crate::replay::ReadError),
    #[error("{}: the log has no tick lines, nothing to plot", path.display())]
    NoTicks { path: PathBuf },
    #[error("cannot create the image {}", path.display())]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot draw {}: {message}", path.display())]
    Draw { path: PathBuf, message: String },
}

impl PlotError {
    /// True for errors the user fixes by changing the command line or the log.
    pub fn is_bad_input(&self) -> bool {
        match self {
            PlotError::Format { .. } | PlotError::NoTicks { .. } | PlotError::Create { .. } => true,
            PlotError::Log(e) => {
                matches!(e, LogError::Bad { .. } | LogError::Empty { .. })
                    || matches!(e, LogError::Read { source, .. }
                    if source.kind() == std::io::ErrorKind::NotFound)
            }
            PlotError::Recording(e) => !matches!(e, crate::replay::ReadError::Io { source, .. }
                if source.kind() != std::io::ErrorKind::NotFound),
            PlotError::Draw { .. } => false,
        }
    }
}

/// The image formats `supervisor plot` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    Svg,
    Png,
}

impl ImageFormat {
    /// The format named by `path`'s extension (case-insensitive), so that a caller can refuse a
    /// bad `--plot` before a run rather than after it.
    pub fn from_path(path: &Path) -> Result<Self, PlotError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("svg") => Ok(ImageFormat::Svg),
            Some("png") => Ok(ImageFormat::Png),
            _ => Err(PlotError::Format {
                path: path.to_path_buf(),
            }),
        }
    }
}

/// Image size in pixels: two square-ish panels side by side.
const SIZE: (u32, u32) = (1800, 860);

/// Reads the log at `log` and writes its picture to `out` (format from the extension).
pub fn plot_log(log: &Path, out: &Path) -> Result<(), PlotError> {
    let format = ImageFormat::from_path(out)?;
    let trajectory = if crate::is_mcap(log) {
        crate::replay::trajectory(&crate::replay::Recording::read(log)?)
    } else {
        read_log(log)?
    };
    if trajectory.ticks.is_empty() {
        return Err(PlotError::NoTicks {
            path: log.to_path_buf(),
        });
    }
    plot_trajectory(&trajectory, out, format)
}

/// Draws `trajectory` (which must hold at least one tick) to `out`.
pub fn plot_trajectory(
    trajectory: &Trajectory,
    out: &Path,
    format: ImageFormat,
) -> Result<(), PlotError> {
    let draw_error = |message: String| PlotError::Draw {
        path: out.to_path_buf(),
        message,
    };
    let scene = Scene::of(trajectory).ok_or_else(|| PlotError::NoTicks {
        path: out.to_path_buf(),
    })?;
    // The backends report a bad path only as a backend error, after drawing: try it first.
    std::fs::File::create(out).map_err(|source| PlotError::Create {
        path: out.to_path_buf(),
        source,
    })?;
    match format {
        ImageFormat::Svg => {
            let root = SVGBackend::new(out, SIZE).into_drawing_area();
            draw(&root, &scene).map_err(draw_error)?;
            root.present().map_err(|e| draw_error(e.to_string()))
        }
        ImageFormat::Png => {
            let root = BitMapBackend::new(out, SIZE).into_drawing_area();
            draw(&root, &scene).map_err(draw_error)?;
            root.present().map_err(|e| draw_error(e.to_string()))
        }
    }
}

type P = (f64, f64);
/// A pixel position, as plotters' backends take it.
type BackendCoord = (i32, i32);

/// What the picture shows, extracted from a log.
struct Scene {
    title: String,
    n: usize,
    leader: Option<usize>,
    /// Per agent, its positions over time (non-finite points dropped).
    paths: Vec<Vec<P>>,
    /// Final positions.
    last: Vec<P>,
    /// 0-based tree links.
    links: Vec<(usize, usize)>,
    /// Centre and direction angles of the mirror lines at the final tick.
    centre: P,
    mirror_angles: Vec<f64>,
    /// The reference's path `r(t)` (maneuver only).
    reference_path: Vec<P>,
    /// Positions at a few ticks before the last, to show the formation on its way.
    snapshots: Vec<Vec<P>>,
    /// `(t, cnv_full)`, `(t, edge_max)`.
    cnv_full: Vec<P>,
    edge_max: Vec<P>,
    lambda_min: f64,
    maneuver: bool,
    /// The law converges to full C_nv (anchored laws); otherwise only the links' residual
    /// decays at `lambda_min`, and the prediction is drawn against it.
    reaches_cnv: bool,
    /// Per agent, the times it was held still, `[t_first, t_after_last)`.
    held: Vec<Vec<P>>,
    /// The faults and recoveries, in time order.
    marks: Vec<Mark>,
}

/// What happened at a time the symmetry panel marks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum MarkKind {
    /// An agent killed (injected or chaos) or found dead.
    Kill,
    /// An agent hung (injected or found silent).
    Hang,
    /// An agent's replacement answered first.
    Restart,
    /// The plant killed or found dead.
    PlantKill,
    /// A new plant resumed.
    PlantRestart,
}

impl MarkKind {
    const ALL: [MarkKind; 5] = [
        MarkKind::Kill,
        MarkKind::Hang,
        MarkKind::Restart,
        MarkKind::PlantKill,
        MarkKind::PlantRestart,
    ];

    fn label(self) -> &'static str {
        match self {
            MarkKind::Kill => "agent killed",
            MarkKind::Hang => "agent hung",
            MarkKind::Restart => "agent restarted (first answer)",
            MarkKind::PlantKill => "plant killed",
            MarkKind::PlantRestart => "plant restarted",
        }
    }

    /// Line style and whether it is dashed.
    fn style(self) -> (ShapeStyle, bool) {
        let (colour, width, dashed) = match self {
            MarkKind::Kill => (RGBColor(200, 0, 0), 1, false),
            MarkKind::Hang => (RGBColor(128, 0, 160), 2, true),
            MarkKind::Restart => (RGBColor(0, 140, 60), 1, true),
            MarkKind::PlantKill => (BLACK, 2, false),
            MarkKind::PlantRestart => (RGBColor(90, 90, 90), 2, true),
        };
        (
            ShapeStyle::from(colour.mix(0.7)).stroke_width(width),
            dashed,
        )
    }
}

/// A time the symmetry panel marks, and whose (1-based agent, `None` for the plant).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Mark {
    t: f64,
    kind: MarkKind,
    agent: Option<usize>,
}

/// The marks of a trajectory's faults: each fault at its tick, its recovery at the tick the
/// replacement first worked.
fn marks(tr: &Trajectory) -> Vec<Mark> {
    let dt = tr.header.dt;
    let mut out = Vec::new();
    for f in &tr.faults {
        let (lost, back) = match (f.is_plant(), f.is_hang()) {
            (true, _) => (MarkKind::PlantKill, MarkKind::PlantRestart),
            (false, true) => (MarkKind::Hang, MarkKind::Restart),
            (false, false) => (MarkKind::Kill, MarkKind::Restart),
        };
        out.push(Mark {
            t: f.tick as f64 * dt,
            kind: lost,
            agent: f.agent,
        });
        if let Some(k) = f.recovered_tick {
            out.push(Mark {
                t: k as f64 * dt,
                kind: back,
                agent: f.agent,
            });
        }
    }
    out.sort_by(|a, b| a.t.total_cmp(&b.t).then(a.kind.cmp(&b.kind)));
    out
}

/// The formation is drawn at this many evenly spaced times of a maneuver (the last included).
const SNAPSHOTS: usize = 5;

fn finite(p: P) -> bool {
    p.0.is_finite() && p.1.is_finite()
}

impl Scene {
    fn of(tr: &Trajectory) -> Option<Self> {
        let h = &tr.header;
        let final_tick = tr.ticks.last()?;
        let maneuver = h.law == Law::Maneuver;
        let mut paths = vec![Vec::with_capacity(tr.ticks.len()); h.n];
        for tick in &tr.ticks {
            for (path, p) in paths.iter_mut().zip(&tick.positions) {
                let p = (p[0], p[1]);
                if finite(p) {
                    path.push(p);
                }
            }
        }
        let last = final_tick.positions.iter().map(|p| (p[0], p[1])).collect();
        let (centre, theta) = match &final_tick.reference {
            Some(r) => ((r.r[0], r.r[1]), r.theta),
            None => ((0.0, 0.0), 0.0),
        };
        let o = h.orientation.sign();
        let mirror_angles = (0..h.n)
            .map(|k| h.phi0 + theta + o * PI * k as f64 / h.n as f64)
            .collect();
        let series = |f: fn(&crate::trajlog::SymmetryRecord) -> f64| {
            tr.ticks
                .iter()
                .map(|t| (t.t, f(&t.symmetry)))
                .filter(|p| finite(*p))
                .collect::<Vec<_>>()
        };
        let law = if maneuver {
            let anchor = h.maneuver_anchor.map_or("rotated", |a| match a {
                formation::ManeuverAnchor::Rotated => "rotated",
                formation::ManeuverAnchor::Fixed => "fixed",
                formation::ManeuverAnchor::None => "none",
            });
            let feedforward = h.maneuver_feedforward.unwrap_or_default().name();
            format!("maneuver law (anchor {anchor}, {feedforward} feed-forward)")
        } else {
            format!("{} law", h.law)
        };
        let leader = h.leader.map_or(String::new(), |l| format!(", leader {l}"));
        let title = format!(
            "C{}v formation, {law}{leader}: n = {}, dt = {}, {} steps, {}",
            h.n,
            h.n,
            h.dt,
            h.steps,
            h.mode.name()
        );
        Some(Self {
            title,
            n: h.n,
            leader: h.leader.map(|l| l - 1),
            paths,
            last,
            links: h
                .tree
                .iter()
                .map(|[a, b]| (a.saturating_sub(1), b.saturating_sub(1)))
                .collect(),
            centre,
            mirror_angles,
            reference_path: tr
                .ticks
                .iter()
                .filter_map(|t| t.reference.map(|r| (r.r[0], r.r[1])))
                .filter(|p| finite(*p))
                .collect(),
            snapshots: (1..SNAPSHOTS)
                .filter_map(|k| tr.ticks.get(k * (tr.ticks.len() - 1) / SNAPSHOTS))
                .map(|t| t.positions.iter().map(|p| (p[0], p[1])).collect())
                .collect(),
            cnv_full: series(|s| s.cnv_full),
            edge_max: series(|s| s.edge_max),
            lambda_min: h.lambda_min,
            maneuver,
            reaches_cnv: h.law.is_anchored(),
            // Tick k is held over its step, from t_k to t_{k+1}.
            held: tr.held.as_ref().map_or_else(Vec::new, |held| {
                held.iter()
                    .map(|ranges| {
                        ranges
                            .iter()
                            .map(|[a, b]| (*a as f64 * h.dt, (*b + 1) as f64 * h.dt))
                            .collect()
                    })
                    .collect()
            }),
            marks: marks(tr),
        })
    }

    /// Radius of the final formation about its centre.
    fn final_radius(&self) -> f64 {
        self.last
            .iter()
            .filter(|p| finite(**p))
            .map(|p| (p.0 - self.centre.0).hypot(p.1 - self.centre.1))
            .fold(0.0, f64::max)
    }
}

/// The colour of agent `i` of `n`: a categorical palette for few agents, hues for many.
fn agent_colour(i: usize, n: usize) -> RGBColor {
    const TAB10: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    if n <= TAB10.len() {
        TAB10[i % TAB10.len()]
    } else {
        let (r, g, b) = HSLColor(i as f64 / n as f64, 0.75, 0.45).rgb();
        RGBColor(r, g, b)
    }
}

const FONT: &str = "sans-serif";
const MARGIN: u32 = 16;
/// Room on the right for the last x label.
const MARGIN_RIGHT: u32 = 30;
const X_LABEL_AREA: u32 = 52;
const Y_LABEL_AREA: u32 = 78;

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, scene: &Scene) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let body = root.titled(&scene.title, (FONT, 30)).map_err(e)?;
    let (w, _) = body.dim_in_pixel();
    let (left, right) = body.split_horizontally(w / 2);
    draw_positions(&left, scene).map_err(e)?;
    draw_symmetry(&right, scene).map_err(e)?;
    Ok(())
}

/// Axis ranges around `points` with the same scale on x and y for a `pixels` plotting area;
/// also returns the data units per pixel.
fn equal_scale_ranges(
    points: impl Iterator<Item = P>,
    pixels: (u32, u32),
) -> (std::ops::Range<f64>, std::ops::Range<f64>, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in points.filter(|p| finite(*p)) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (-1.0, 1.0, -1.0, 1.0);
    }
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let min_span = 1e-9 * cx.abs().max(cy.abs()).max(1.0);
    let (pw, ph) = (f64::from(pixels.0.max(1)), f64::from(pixels.1.max(1)));
    let per_pixel = 1.08 * ((x1 - x0).max(min_span) / pw).max((y1 - y0).max(min_span) / ph);
    let (hx, hy) = (per_pixel * pw / 2.0, per_pixel * ph / 2.0);
    (cx - hx..cx + hx, cy - hy..cy + hy, per_pixel)
}

/// The part of the line through `c` at angle `a` inside the circle of radius `half` about `c`,
/// clipped to the box `xr` x `yr`.
fn mirror_segment(
    c: P,
    a: f64,
    half: f64,
    xr: &std::ops::Range<f64>,
    yr: &std::ops::Range<f64>,
) -> Option<(P, P)> {
    let (dy, dx) = a.sin_cos();
    let (mut t0, mut t1) = (-half, half);
    for (p, d, lo, hi) in [(c.0, dx, xr.start, xr.end), (c.1, dy, yr.start, yr.end)] {
        if d.abs() < 1e-12 {
            if p < lo || p > hi {
                return None;
            }
        } else {
            let (a, b) = ((lo - p) / d, (hi - p) / d);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
    }
    (t0 < t1).then_some((
        (c.0 + t0 * dx, c.1 + t0 * dy),
        (c.0 + t1 * dx, c.1 + t1 * dy),
    ))
}

/// Drops points closer than `min_step` to the last kept one (keeps the last point).
fn thin(path: &[P], min_step: f64) -> Vec<P> {
    let mut out: Vec<P> = Vec::with_capacity(path.len().min(4096));
    for (k, &p) in path.iter().enumerate() {
        let far = out
            .last()
            .is_none_or(|q| (p.0 - q.0).hypot(p.1 - q.1) >= min_step);
        if far || k + 1 == path.len() {
            out.push(p);
        }
    }
    out
}

/// Drawing sizes that depend on the swarm size, so that n = 64 stays readable.
#[derive(Debug, Clone, Copy)]
struct Sizes {
    /// Too many agents to number them.
    many: bool,
    marker: i32,
    path_width: u32,
    link_width: u32,
}

impl Sizes {
    fn of(n: usize) -> Self {
        let many = n > 16;
        Self {
            many,
            marker: if many { 3 } else { 5 },
            path_width: if many { 1 } else { 2 },
            link_width: if many { 1 } else { 2 },
        }
    }
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;
type Range = std::ops::Range<f64>;

/// A corner of a chart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Corner {
    UpperLeft,
    UpperRight,
    LowerLeft,
    LowerRight,
}

impl Corner {
    fn left(self) -> bool {
        matches!(self, Corner::UpperLeft | Corner::LowerLeft)
    }
    fn upper(self) -> bool {
        matches!(self, Corner::UpperLeft | Corner::UpperRight)
    }
    fn legend_position(self) -> SeriesLabelPosition {
        match self {
            Corner::UpperLeft => SeriesLabelPosition::UpperLeft,
            Corner::UpperRight => SeriesLabelPosition::UpperRight,
            Corner::LowerLeft => SeriesLabelPosition::LowerLeft,
            Corner::LowerRight => SeriesLabelPosition::LowerRight,
        }
    }
}

/// A legend glyph: a short line in `style`.
fn legend_line(style: ShapeStyle) -> impl Fn(BackendCoord) -> PathElement<BackendCoord> {
    move |(x, y)| PathElement::new(vec![(x - 12, y), (x + 12, y)], style)
}

/// Mirror lines: dashed for few agents; for many, solid and faint (dashes would hatch).
fn mirror_style(n: usize) -> (ShapeStyle, bool) {
    if n > 16 {
        (
            ShapeStyle::from(RGBColor(70, 70, 70).mix(0.25)).stroke_width(1),
            false,
        )
    } else {
        (
            ShapeStyle::from(RGBColor(70, 70, 70).mix(0.6)).stroke_width(1),
            true,
        )
    }
}

fn link_style(sizes: Sizes) -> ShapeStyle {
    ShapeStyle::from(BLACK).stroke_width(sizes.link_width)
}

/// The final formation: mirror lines (half-length `half` about the centre), links, positions,
/// the leader and, for few agents, their numbers. Labels the series when `legend` is set.
fn draw_formation<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    scene: &Scene,
    (xr, yr): (&Range, &Range),
    half: f64,
    legend: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let sizes = Sizes::of(scene.n);
    let (mirror, dashed) = mirror_style(scene.n);
    let mut first = legend;
    for &a in &scene.mirror_angles {
        if let Some((p, q)) = mirror_segment(scene.centre, a, half, xr, yr) {
            let s = if dashed {
                chart.draw_series(DashedLineSeries::new([p, q], 6, 4, mirror))?
            } else {
                chart.draw_series(LineSeries::new([p, q], mirror))?
            };
            if first {
                s.label(format!("mirror lines of C{}v", scene.n))
                    .legend(move |(x, y)| {
                        EmptyElement::at((x, y))
                            + PathElement::new(vec![(-12, 0), (-4, 0)], mirror)
                            + PathElement::new(vec![(1, 0), (9, 0)], mirror)
                    });
                first = false;
            }
        }
    }
    let link = link_style(sizes);
    let mut first = legend;
    for &(a, b) in &scene.links {
        let (Some(&p), Some(&q)) = (scene.last.get(a), scene.last.get(b)) else {
            continue;
        };
        if !(finite(p) && finite(q)) {
            continue;
        }
        let s = chart.draw_series(LineSeries::new([p, q], link))?;
        if first {
            s.label("final formation and its links")
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(-12, 0), (12, 0)], link)
                        + Circle::new((0, 0), 4, BLACK.filled())
                });
            first = false;
        }
    }
    let marker = sizes.marker;
    chart.draw_series(
        scene
            .last
            .iter()
            .enumerate()
            .filter(|(_, p)| finite(**p))
            .map(|(i, &p)| {
                EmptyElement::at(p)
                    + Circle::new((0, 0), marker, agent_colour(i, scene.n).filled())
                    + Circle::new((0, 0), marker, BLACK.stroke_width(1))
            }),
    )?;
    if let Some(&p) = scene.leader.and_then(|l| scene.last.get(l))
        && finite(p)
    {
        let s = chart.draw_series([Circle::new(p, marker + 5, BLACK.stroke_width(2))])?;
        if legend {
            s.label("leader")
                .legend(move |c| Circle::new(c, 7, BLACK.stroke_width(2)));
        }
    }
    if !sizes.many {
        // Agent numbers beside their final positions, pushed away from the centre.
        let numbers = scene
            .last
            .iter()
            .enumerate()
            .filter(|(_, p)| finite(**p))
            .map(|(i, &p)| {
                let (dx, dy) = (p.0 - scene.centre.0, p.1 - scene.centre.1);
                let r = dx.hypot(dy).max(1e-300);
                let push = if Some(i) == scene.leader { 22.0 } else { 15.0 };
                let off = ((push * dx / r) as i32 - 5, (-push * dy / r) as i32 - 9);
                EmptyElement::at(p) + Text::new(format!("{}", i + 1), off, (FONT, 18))
            });
        chart.draw_series(numbers)?;
    }
    Ok(())
}

/// Plotting-area pixels of a chart with our margins and label areas on an area of `dim`.
fn plot_pixels(dim: (u32, u32), labels: bool) -> (u32, u32) {
    let (lx, ly) = if labels {
        (X_LABEL_AREA, Y_LABEL_AREA)
    } else {
        (0, 0)
    };
    (
        dim.0.saturating_sub(MARGIN + MARGIN_RIGHT + ly),
        dim.1.saturating_sub(2 * MARGIN + lx),
    )
}

fn draw_positions<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scene: &Scene,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let sizes = Sizes::of(scene.n);
    let caption = if scene.maneuver {
        "Paths, final formation, its links and mirror lines"
    } else {
        "Paths, final formation, its links and mirror lines (through the origin)"
    };
    let area = area.titled(caption, (FONT, 22))?;
    let pixels = plot_pixels(area.dim_in_pixel(), true);
    let all = scene
        .paths
        .iter()
        .flatten()
        .chain(&scene.reference_path)
        .copied();
    let (xr, yr, per_pixel) = equal_scale_ranges(all, pixels);
    let mut chart = ChartBuilder::on(&area)
        .margin(MARGIN)
        .margin_right(MARGIN_RIGHT)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(xr.clone(), yr.clone())?;
    chart
        .configure_mesh()
        .light_line_style(TRANSPARENT)
        .bold_line_style(BLACK.mix(0.08))
        .x_desc("x")
        .y_desc("y")
        .x_label_formatter(&axis_label)
        .y_label_formatter(&axis_label)
        .label_style((FONT, 18))
        .axis_desc_style((FONT, 20))
        .draw()?;

    // The final formation is drawn again, enlarged, in an inset when it is small here.
    let radius = scene.final_radius();
    let view = (xr.end - xr.start).min(yr.end - yr.start);
    let half = (1.35 * radius).max(40.0 * per_pixel);
    let inset = radius > 1e-12 * view && 2.0 * half < 0.12 * view;

    // The reference path r(t).
    if scene.reference_path.len() > 1 {
        let style = ShapeStyle::from(BLACK.mix(0.75)).stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new(
                thin(&scene.reference_path, per_pixel),
                10,
                6,
                style,
            ))?
            .label("reference r(t)")
            .legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(-12, 0), (-3, 0)], style)
                    + PathElement::new(vec![(3, 0), (12, 0)], style)
            });
    }

    // Snapshots of the formation along a maneuver.
    if scene.maneuver {
        let style = ShapeStyle::from(BLACK.mix(0.55)).stroke_width(1);
        let mut first = true;
        for snapshot in &scene.snapshots {
            for &(a, b) in &scene.links {
                let (Some(&p), Some(&q)) = (snapshot.get(a), snapshot.get(b)) else {
                    continue;
                };
                if finite(p) && finite(q) {
                    let s = chart.draw_series(LineSeries::new([p, q], style))?;
                    if first {
                        s.label("formation on the way").legend(legend_line(style));
                        first = false;
                    }
                }
            }
        }
    }

    // Paths, thinned to about one point per pixel.
    for (i, path) in scene.paths.iter().enumerate() {
        let colour = agent_colour(i, scene.n);
        let s = chart.draw_series(LineSeries::new(
            thin(path, per_pixel),
            ShapeStyle::from(colour.mix(0.85)).stroke_width(sizes.path_width),
        ))?;
        if i == 0 {
            s.label("paths (one colour per agent)")
                .legend(legend_line(colour.stroke_width(2)));
        }
    }
    let start_marker = if sizes.many { 3 } else { 5 };
    chart
        .draw_series(scene.paths.iter().enumerate().filter_map(|(i, path)| {
            let colour = agent_colour(i, scene.n);
            path.first()
                .map(|&p| Circle::new(p, start_marker, colour.stroke_width(2)))
        }))?
        .label("start")
        .legend(move |c| Circle::new(c, 5, BLACK.stroke_width(2)));

    draw_formation(&mut chart, scene, (&xr, &yr), half, true)?;

    let corners = quiet_corners(scene, &xr, &yr);
    if inset {
        let zoom = (scene.centre.0 - half..scene.centre.0 + half).clone();
        let zoom_y = scene.centre.1 - half..scene.centre.1 + half;
        let frame = ShapeStyle::from(BLACK.mix(0.5)).stroke_width(1);
        chart
            .draw_series([Rectangle::new(
                [(zoom.start, zoom_y.start), (zoom.end, zoom_y.end)],
                frame,
            )])?
            .label("zoomed in the inset")
            .legend(move |(x, y)| Rectangle::new([(x - 8, y - 6), (x + 8, y + 6)], frame));
        let corner = corners.get(1).copied().unwrap_or(Corner::LowerRight);
        draw_inset(&chart, scene, corner, pixels, per_pixel)?;
    }

    chart
        .configure_series_labels()
        .position(
            corners
                .first()
                .copied()
                .unwrap_or(Corner::UpperLeft)
                .legend_position(),
        )
        .background_style(WHITE.mix(0.88))
        .border_style(BLACK.mix(0.4))
        .label_font((FONT, 17))
        .draw()?;
    Ok(())
}

/// The final formation enlarged, in a square in `corner` of the positions chart.
fn draw_inset<DB: DrawingBackend>(
    chart: &Chart<'_, DB>,
    scene: &Scene,
    corner: Corner,
    pixels: (u32, u32),
    per_pixel: f64,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let side = (0.4 * f64::from(pixels.0.min(pixels.1))) as u32;
    let pad = 12;
    let x = if corner.left() {
        pad
    } else {
        pixels.0.saturating_sub(side + pad)
    };
    let y = if corner.upper() {
        pad
    } else {
        pixels.1.saturating_sub(side + pad)
    };
    let outer = chart
        .plotting_area()
        .strip_coord_spec()
        .shrink((x, y), (side, side));
    outer.fill(&WHITE)?;
    outer.draw(&Rectangle::new(
        [(0, 0), (side as i32 - 1, side as i32 - 1)],
        BLACK.mix(0.5).stroke_width(1),
    ))?;
    let caption_height = 26;
    let body = outer.margin(caption_height, 8, 8, 8);
    let inner = body.dim_in_pixel();
    let radius = scene.final_radius();
    let c = scene.centre;
    let corners = [(c.0 - radius, c.1 - radius), (c.0 + radius, c.1 + radius)];
    let (xr, yr, inset_per_pixel) = equal_scale_ranges(corners.into_iter(), inner);
    // Leave room for the numbers around the formation.
    let grow = 1.0 + 44.0 / f64::from(inner.0.min(inner.1).max(1));
    let (xr, yr) = (scale_range(&xr, grow), scale_range(&yr, grow));
    let mut inset = ChartBuilder::on(&body).build_cartesian_2d(xr.clone(), yr.clone())?;
    draw_formation(&mut inset, scene, (&xr, &yr), f64::INFINITY, false)?;
    let zoom = per_pixel / (inset_per_pixel * grow);
    let caption = format!(
        "final formation, enlarged ×{}",
        axis_label(&round_significant(zoom, 2))
    );
    let style = TextStyle::from((FONT, 16).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
    outer.draw(&Text::new(caption, (side as i32 / 2, 6), style))?;
    Ok(())
}

fn scale_range(r: &Range, k: f64) -> Range {
    let (c, h) = ((r.start + r.end) / 2.0, (r.end - r.start) / 2.0 * k);
    c - h..c + h
}

fn round_significant(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(digits - 1 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// Formats a linear-axis label with no trailing zeros: `-2`, `0.5`, `120`.
fn axis_label(v: &f64) -> String {
    let text = format!("{:.4}", v);
    let text = text.trim_end_matches('0').trim_end_matches('.');
    match text {
        "-0" => "0".to_string(),
        t => t.to_string(),
    }
}

/// The corners of the positions chart, the one with the fewest points first (for the legend,
/// then the inset).
fn quiet_corners(scene: &Scene, xr: &Range, yr: &Range) -> Vec<Corner> {
    let (wx, wy) = (0.42 * (xr.end - xr.start), 0.42 * (yr.end - yr.start));
    let mut corners = [
        Corner::UpperLeft,
        Corner::UpperRight,
        Corner::LowerLeft,
        Corner::LowerRight,
    ];
    let count = |left: bool, upper: bool| {
        let inside = |p: &&P| {
            let in_x = if left {
                p.0 < xr.start + wx
            } else {
                p.0 > xr.end - wx
            };
            let in_y = if upper {
                p.1 > yr.end - wy
            } else {
                p.1 < yr.start + wy
            };
            in_x && in_y
        };
        // Weigh the thinned paths (what is drawn) rather than the raw samples.
        let per_pixel = (xr.end - xr.start) / 700.0;
        scene
            .paths
            .iter()
            .map(|path| thin(path, per_pixel).iter().filter(inside).count())
            .sum::<usize>()
            + scene.last.iter().filter(inside).count()
    };
    corners.sort_by_cached_key(|c| count(c.left(), c.upper()));
    corners.to_vec()
}

/// Log-axis ticks: powers of ten (every k-th for a wide range), with 2 and 5 for a narrow one.
fn log_key_points(bottom: f64, top: f64) -> Vec<f64> {
    let (e0, e1) = (bottom.log10().ceil() as i32, top.log10().floor() as i32);
    let decades = (e1 - e0).max(0);
    let step = ((f64::from(decades) / 10.0).ceil() as usize).max(1);
    let mut keys: Vec<f64> = (e0..=e1).step_by(step).map(|e| 10f64.powi(e)).collect();
    if decades < 3 {
        for e in e0 - 1..=e1 {
            for m in [2.0, 5.0] {
                let v = m * 10f64.powi(e);
                if (bottom..=top).contains(&v) {
                    keys.push(v);
                }
            }
        }
        keys.sort_by(f64::total_cmp);
    }
    keys
}

/// Formats a log-axis label: `1e-6`, `3e-4`; plain (`0.05`, `20`) when `plain`.
fn log_label(v: f64, plain: bool) -> String {
    if v <= 0.0 {
        return String::new();
    }
    if plain {
        return axis_label(&v);
    }
    let e = v.log10().floor();
    let m = v / 10f64.powf(e);
    if (m - 1.0).abs() < 1e-6 {
        format!("1e{e}")
    } else {
        format!("{m:.0}e{e}")
    }
}

fn draw_symmetry<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    scene: &Scene,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let caption = if scene.maneuver {
        "Symmetry error in the moving frame ζ = R(θ)ᵀ(p − r)/s"
    } else {
        "Symmetry error"
    };
    let area = area.titled(caption, (FONT, 22))?;
    let values = || scene.cnv_full.iter().chain(&scene.edge_max).map(|p| p.1);
    let top = values().fold(f64::MIN_POSITIVE, f64::max) * 3.0;
    let smallest = values().filter(|v| *v > 0.0).fold(top, f64::min);
    let bottom = (smallest / 3.0).max(top * 1e-18);
    let times = || scene.cnv_full.iter().chain(&scene.edge_max).map(|p| p.0);
    let t0 = times().fold(f64::MAX, f64::min);
    let t1 = times().fold(f64::MIN, f64::max);
    let (t0, t1) = if t0 < t1 {
        (t0, t1)
    } else {
        (t0.min(0.0), t0.max(0.0) + 1.0)
    };

    let plain = bottom >= 1e-3 && top <= 1e4;
    let mut chart = ChartBuilder::on(&area)
        .margin(MARGIN)
        .margin_right(MARGIN_RIGHT)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(
            t0..t1,
            (bottom..top)
                .log_scale()
                .with_key_points(log_key_points(bottom, top)),
        )?;
    chart
        .configure_mesh()
        .light_line_style(TRANSPARENT)
        .bold_line_style(BLACK.mix(0.08))
        .x_desc("time t [s]")
        .y_desc("residual (max over agents)")
        .x_label_formatter(&axis_label)
        .y_label_formatter(&|v| log_label(*v, plain))
        .label_style((FONT, 18))
        .axis_desc_style((FONT, 20))
        .draw()?;

    draw_faults(&mut chart, scene, (t0..t1, bottom..top))?;

    let clamp =
        |series: &[P]| -> Vec<P> { series.iter().map(|&(t, v)| (t, v.max(bottom))).collect() };
    let blue = RGBColor(31, 119, 180);
    let orange = RGBColor(255, 127, 14);
    chart
        .draw_series(LineSeries::new(
            clamp(&scene.edge_max),
            orange.stroke_width(2),
        ))?
        .label("edge_max: worst tree link |p_i − τ p_j|")
        .legend(move |(x, y)| {
            PathElement::new(vec![(x - 10, y), (x + 10, y)], orange.stroke_width(2))
        });
    chart
        .draw_series(LineSeries::new(
            clamp(&scene.cnv_full),
            blue.stroke_width(3),
        ))?
        .label(format!("cnv_full: distance to C{}v symmetry", scene.n))
        .legend(move |(x, y)| {
            PathElement::new(vec![(x - 10, y), (x + 10, y)], blue.stroke_width(3))
        });

    // The predicted decay e0 exp(-lambda_min (t - t_first)), down to the axis floor, from the
    // first point of the residual the law drives to zero.
    let decaying = if scene.reaches_cnv {
        &scene.cnv_full
    } else {
        &scene.edge_max
    };
    if let Some(&(ts, e0)) = decaying.iter().find(|p| p.1 > 0.0)
        && scene.lambda_min > 0.0
    {
        let t_floor = ts + (e0 / bottom).ln() / scene.lambda_min;
        let t_end = t_floor.min(t1);
        let k = 200;
        let line: Vec<P> = (0..=k)
            .map(|j| {
                let t = ts + (t_end - ts) * j as f64 / k as f64;
                (t, e0 * (-scene.lambda_min * (t - ts)).exp())
            })
            .collect();
        let style = ShapeStyle::from(BLACK).stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new(line, 8, 6, style))?
            .label(format!(
                "predicted slope −λ_min: e0·exp(−λ_min t), λ_min = {:.4} /s",
                scene.lambda_min
            ))
            .legend(move |(x, y)| {
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(-12, 0), (-3, 0)], style)
                    + PathElement::new(vec![(3, 0), (12, 0)], style)
            });
    }

    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font((FONT, 17))
        .draw()?;
    Ok(())
}

type LogChart<'a, DB> = ChartContext<
    'a,
    DB,
    Cartesian2d<RangedCoordf64, plotters::coord::combinators::WithKeyPoints<LogCoord<f64>>>,
>;

/// Each agent's held times shaded in its colour (behind the residuals) and the faults marked
/// by vertical lines with a glyph at the foot of the panel, one legend entry per kind.
fn draw_faults<'a, DB: DrawingBackend + 'a>(
    chart: &mut LogChart<'a, DB>,
    scene: &Scene,
    (times, values): (Range, Range),
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (bottom, top) = (values.start, values.end);
    let clip = |t: f64| t.clamp(times.start, times.end);
    // A hold of a few ticks in a long run is narrower than a pixel: draw it two pixels wide.
    let pixels = f64::from(chart.plotting_area().dim_in_pixel().0.max(1));
    let min_width = 2.0 * (times.end - times.start) / pixels;
    let held_agents: Vec<usize> = (0..scene.held.len())
        .filter(|&i| !scene.held[i].is_empty())
        .collect();
    for &i in &held_agents {
        let fill = agent_colour(i, scene.n).mix(0.25).filled();
        chart.draw_series(scene.held[i].iter().map(|&(a, b)| {
            let b = b.max(a + min_width);
            Rectangle::new([(clip(a), bottom), (clip(b), top)], fill)
        }))?;
    }
    if !held_agents.is_empty() {
        // One entry for them all, its swatch in the colours of (the first few of) the agents
        // held: a legend line per agent would hide the residuals.
        let colours: Vec<RGBColor> = held_agents
            .iter()
            .take(3)
            .map(|&i| agent_colour(i, scene.n))
            .collect();
        let swatch = move |k: usize| {
            let x0 = -12 + 8 * k as i32;
            let c = colours
                .get(k % colours.len().max(1))
                .copied()
                .unwrap_or(BLACK);
            Rectangle::new([(x0, -6), (x0 + 8, 6)], c.mix(0.6).filled())
        };
        let label = if held_agents.len() <= 4 {
            let names: Vec<String> = held_agents.iter().map(|i| (i + 1).to_string()).collect();
            format!("held (u = 0), in its colour: agent {}", names.join(", "))
        } else {
            format!(
                "held (u = 0), in the agent's colour: {} agents",
                held_agents.len()
            )
        };
        chart
            .draw_series(std::iter::empty::<Rectangle<P>>())?
            .label(label)
            .legend(move |(x, y)| EmptyElement::at((x, y)) + swatch(0) + swatch(1) + swatch(2));
    }
    // The glyphs sit in the lowest twentieth of the (log) axis.
    let foot = bottom * (top / bottom).powf(0.03);
    for kind in MarkKind::ALL {
        let at: Vec<&Mark> = scene.marks.iter().filter(|m| m.kind == kind).collect();
        if at.is_empty() {
            continue;
        }
        let (style, dashed) = kind.style();
        for m in &at {
            let line = [(m.t, bottom), (m.t, top)];
            if dashed {
                chart.draw_series(DashedLineSeries::new(line, 7, 5, style))?;
            } else {
                chart.draw_series(LineSeries::new(line, style))?;
            }
        }
        let filled = ShapeStyle::from(style.color).filled();
        let bar = move |(x, y): BackendCoord| {
            EmptyElement::at((x, y)) + PathElement::new(vec![(0, -8), (0, 8)], style)
        };
        let at_foot = at.iter().map(|m| (m.t, foot));
        let s = match kind {
            MarkKind::Kill | MarkKind::PlantKill => {
                let s =
                    chart.draw_series(at_foot.map(|p| Cross::new(p, 6, style.stroke_width(3))))?;
                s.legend(move |c| bar(c) + Cross::new((0, 0), 5, style.stroke_width(2)))
            }
            MarkKind::Hang => {
                let s = chart.draw_series(at_foot.map(|p| TriangleMarker::new(p, 7, filled)))?;
                s.legend(move |c| bar(c) + TriangleMarker::new((0, 0), 6, filled))
            }
            MarkKind::Restart | MarkKind::PlantRestart => {
                let s = chart.draw_series(at_foot.map(|p| Circle::new(p, 5, filled)))?;
                s.legend(move |c| bar(c) + Circle::new((0, 0), 4, filled))
            }
        };
        let agents: std::collections::BTreeSet<usize> = at.iter().filter_map(|m| m.agent).collect();
        let label = match kind {
            MarkKind::PlantKill | MarkKind::PlantRestart => {
                format!("{} ({})", kind.label(), at.len())
            }
            _ if agents.len() <= 4 => format!(
                "{} ({}: agent {})",
                kind.label(),
                at.len(),
                agents
                    .iter()
                    .map(usize::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            _ => format!("{} ({}, {} agents)", kind.label(), at.len(), agents.len()),
        };
        s.label(label);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_predicted_plotting_area_is_the_real_one() {
        let mut svg = String::new();
        let root = SVGBackend::with_string(&mut svg, (900, 800)).into_drawing_area();
        let area = root.titled("caption", (FONT, 22)).expect("title");
        let predicted = plot_pixels(area.dim_in_pixel(), true);
        let chart = ChartBuilder::on(&area)
            .margin(MARGIN)
            .margin_right(MARGIN_RIGHT)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)
            .expect("chart");
        assert_eq!(chart.plotting_area().dim_in_pixel(), predicted);
    }

    #[test]
    fn ranges_have_one_scale_for_x_and_y() {
        let points = [(-3.0, 1.0), (5.0, 2.0), (0.0, -0.5)];
        let (xr, yr, per_pixel) = equal_scale_ranges(points.into_iter(), (700, 500));
        assert!(((xr.end - xr.start) / 700.0 - per_pixel).abs() < 1e-12);
        assert!(((yr.end - yr.start) / 500.0 - per_pixel).abs() < 1e-12);
        for (x, y) in points {
            assert!(xr.contains(&x) && yr.contains(&y));
        }
    }

    #[test]
    fn mirror_segments_are_clipped_to_the_view() {
        let (xr, yr) = (-1.0..1.0, -2.0..2.0);
        let (p, q) = mirror_segment((0.0, 0.0), 0.0, f64::INFINITY, &xr, &yr).expect("inside");
        assert_eq!((p, q), ((-1.0, 0.0), (1.0, 0.0)));
        let (p, q) = mirror_segment((0.0, 0.0), PI / 2.0, 0.5, &xr, &yr).expect("inside");
        assert!((p.1 + 0.5).abs() < 1e-12 && (q.1 - 0.5).abs() < 1e-12);
        assert!(mirror_segment((5.0, 5.0), 0.0, 1.0, &xr, &yr).is_none());
    }

    #[test]
    fn axis_labels_are_short() {
        assert_eq!(axis_label(&-0.0), "0");
        assert_eq!(axis_label(&20.0), "20");
        assert_eq!(axis_label(&0.30000000000000004), "0.3");
        assert_eq!(log_label(1e-6, false), "1e-6");
        assert_eq!(log_label(5e-3, false), "5e-3");
        assert_eq!(log_label(0.05, true), "0.05");
        assert_eq!(log_key_points(1e-12, 10.0).len(), 7);
        assert_eq!(
            log_key_points(0.3, 20.0),
            vec![0.5, 1.0, 2.0, 5.0, 10.0, 20.0]
        );
    }
}
