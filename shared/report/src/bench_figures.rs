//! SVG figures of `cadet bench --out DIR`: the influence–physics plane with
//! the PCR decision regions (paper Fig. 4 (b)), two bird's-eye scenes (a
//! representative one, Fig. 4 (a), and the largest TCM correction, Fig. 7),
//! the method comparison (Fig. 6), the sensitivity sweeps (Fig. 10) and the
//! planner × module matrix (Table IV's flag F1).
//!
//! The bar and line charts read the bench report over seeds (an error bar
//! is its sd; an undefined flag F1, the no-module row, is skipped); the plane
//! and the scenes read [`FigureData`], which the report does not carry.

use std::fmt::Write as _;

use cadet_core::bench::experiments::{FigureData, PlanePoint, SceneView};
use cadet_core::bench::report::{BenchReport, Stat};
use cadet_core::bench::spurgen::{Category, PLAN_DT_S};
use cadet_core::geometry::box_corners;
use cadet_core::method::correction::progress_m;
use cadet_core::method::pcr::flag_boundary;

use crate::Figure;
use crate::palette::{
    ACCENT, ACCENT_FILL, BENIGN, BENIGN_FILL, CAUSAL, CAUSAL_FILL, HAIRLINE, INK, PANEL, SECONDARY, SPURIOUS, SPURIOUS_FILL, WHITE,
    category_color, role_colors,
};
use crate::svg::{
    Corridor, Key, Labeller, Paint, Rect, Svg, TextStyle, agent_box, agent_marks, corridor_edges, corridor_fill, ego, header, legend,
    legend_row, legend_width, text_width, ticks,
};

/// The drawn stretch of the corridor in the scenes, metres.
const CORRIDOR_X_M: (f64, f64) = (-5.0, 65.0);

// ---------------------------------------------------------------- entry point

/// The names of every figure [`bench_figures`] can write, in its order.
pub const BENCH_FIGURES: [&str; 6] =
    ["plane.svg", "scene.svg", "largest_correction.svg", "comparison.svg", "sensitivity.svg", "matrix.svg"];

/// Every figure, in order: `plane.svg`, `scene.svg`, `largest_correction.svg`
/// (only when `data.largest` is set), `comparison.svg`, `sensitivity.svg`,
/// `matrix.svg` ([`BENCH_FIGURES`]).
pub fn bench_figures(report: &BenchReport, data: &FigureData) -> Vec<Figure> {
    let corridor = Corridor { half_width_m: data.physics.config().lane_half_width_m, x: CORRIDOR_X_M };
    let mut figures = vec![Figure::new("plane.svg", plane_figure(data))];
    let example = &data.example;
    let title = format!("SpurGen scene in {} conditions: PCR audit, base and TCM plans", example.scene.environment.name());
    figures.push(Figure::new("scene.svg", scene_figure(example, &title, corridor)));
    if let Some(largest) = &data.largest {
        let (base, tcm) = (progress_m(&largest.frame.base_plan), progress_m(&largest.tcm_plan));
        let title = format!("Largest TCM correction: base plan {base:.1} m → TCM plan {tcm:.1} m ({:+.1} m)", tcm - base);
        figures.push(Figure::new("largest_correction.svg", scene_figure(largest, &title, corridor)));
    }
    figures.push(Figure::new("comparison.svg", comparison_figure(report)));
    figures.push(Figure::new("sensitivity.svg", sensitivity_figure(report, data)));
    figures.push(Figure::new("matrix.svg", matrix_figure(report)));
    figures
}

// ---------------------------------------------------------------- axes

/// A plot area and its data ranges; a reversed range flips the axis.
#[derive(Debug, Clone, Copy)]
struct Plot {
    left: f64,
    top: f64,
    width: f64,
    height: f64,
    x: (f64, f64),
    y: (f64, f64),
}

impl Plot {
    fn px(&self, v: f64) -> f64 {
        self.left + (v - self.x.0) / (self.x.1 - self.x.0) * self.width
    }
    fn py(&self, v: f64) -> f64 {
        self.top + self.height - (v - self.y.0) / (self.y.1 - self.y.0) * self.height
    }
    fn at(&self, x: f64, y: f64) -> (f64, f64) {
        (self.px(x), self.py(y))
    }
    fn right(&self) -> f64 {
        self.left + self.width
    }
    fn bottom(&self) -> f64 {
        self.top + self.height
    }
    /// The plot area as a page rectangle (x, y, width, height).
    fn area(&self) -> (f64, f64, f64, f64) {
        (self.left, self.top, self.width, self.height)
    }
    fn clamp_y(&self, v: f64) -> f64 {
        v.clamp(self.y.0.min(self.y.1), self.y.0.max(self.y.1))
    }
    fn background(&self, svg: &mut Svg) {
        svg.rect(self.left, self.top, self.width, self.height, Paint::fill(PANEL));
    }
    fn border(&self, svg: &mut Svg) {
        svg.rect(self.left, self.top, self.width, self.height, Paint::stroke(HAIRLINE, 1.0));
    }
    /// Horizontal grid lines, tick labels on the left, rotated axis label.
    fn y_axis(&self, svg: &mut Svg, ticks: &[f64], label: &str) {
        let decimals = tick_decimals(ticks);
        for &t in ticks {
            let y = self.py(t);
            svg.line((self.left, y), (self.right(), y), Paint::stroke(HAIRLINE, 0.6).opacity(0.7));
            svg.text((self.left - 6.0, y + 4.0), &format!("{t:.decimals$}"), TextStyle::new(11.0).end().color(SECONDARY));
        }
        svg.text((self.left - 44.0, self.top + self.height / 2.0), label, TextStyle::new(12.0).middle().vertical());
    }
    /// Vertical grid lines, tick labels below, axis label under them.
    fn x_axis(&self, svg: &mut Svg, ticks: &[f64], label: &str) {
        let decimals = tick_decimals(ticks);
        for &t in ticks {
            let x = self.px(t);
            svg.line((x, self.top), (x, self.bottom()), Paint::stroke(HAIRLINE, 0.6).opacity(0.7));
            svg.text((x, self.bottom() + 15.0), &format!("{t:.decimals$}"), TextStyle::new(11.0).middle().color(SECONDARY));
        }
        svg.text((self.left + self.width / 2.0, self.bottom() + 34.0), label, TextStyle::new(12.0).middle());
    }
}

/// Decimals that tell the ticks apart.
fn tick_decimals(ticks: &[f64]) -> usize {
    let step = ticks.windows(2).map(|w| (w[1] - w[0]).abs()).fold(f64::INFINITY, f64::min);
    if !step.is_finite() || step >= 1.0 - 1e-9 {
        0
    } else if step >= 0.1 - 1e-9 {
        1
    } else {
        2
    }
}

/// A vertical error bar with caps, clipped to the plot's y range.
fn error_bar(svg: &mut Svg, plot: &Plot, x: f64, value: f64, sd: f64) {
    if sd <= 0.0 {
        return;
    }
    let (lo, hi) = (plot.py(plot.clamp_y(value - sd)), plot.py(plot.clamp_y(value + sd)));
    let ink = Paint::stroke(INK, 1.2);
    svg.line((x, lo), (x, hi), ink);
    svg.line((x - 4.0, lo), (x + 4.0, lo), ink);
    svg.line((x - 4.0, hi), (x + 4.0, hi), ink);
}

// ---------------------------------------------------------------- report access

/// "mean ± sd over N seeds".
fn seeds_note(report: &BenchReport) -> String {
    match report.config.seeds {
        1 => String::from("1 seed (no spread)"),
        n => format!("mean ± sd over {n} seeds"),
    }
}

/// A bar of a number over seeds.
fn bar(label: &str, s: Stat, accent: bool) -> Bar {
    Bar { label: label.to_string(), value: s.mean, sd: s.spread(), accent }
}

// ---------------------------------------------------------------- 1. plane

#[derive(Debug, Clone, Copy)]
struct Spread {
    n: usize,
    rho: (f64, f64),
    influence: (f64, f64),
}

/// Mean and sample sd of rho and I over the points of one category.
fn spread(points: &[&PlanePoint]) -> Option<Spread> {
    if points.is_empty() {
        return None;
    }
    let n = points.len() as f64;
    let stat = |f: fn(&PlanePoint) -> f64| {
        let mean = points.iter().map(|p| f(p)).sum::<f64>() / n;
        let var = if points.len() > 1 { points.iter().map(|p| (f(p) - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
        (mean, var.sqrt())
    };
    Some(Spread { n: points.len(), rho: stat(|p| p.rho), influence: stat(|p| p.influence) })
}

/// Points drawn on the same pixel by at least `STACK_MIN` agents (e.g. every
/// tree at rho = 0, I = 0): their page position, count and per-category
/// breakdown, so the figure can say what the overplotting hides.
fn stacks(points: &[PlanePoint], plot: &Plot) -> Vec<((f64, f64), usize, String)> {
    const STACK_MIN: usize = 25;
    let mut cells: Vec<((i64, i64), [usize; Category::ALL.len()])> = Vec::new();
    for pt in points {
        let (x, y) = plot.at(pt.rho.clamp(0.0, 1.0), pt.influence.clamp(0.0, 1.0));
        let cell = (x.round() as i64, y.round() as i64);
        let i = cells.iter().position(|(c, _)| *c == cell).unwrap_or_else(|| {
            cells.push((cell, [0; Category::ALL.len()]));
            cells.len() - 1
        });
        cells[i].1[pt.category.index()] += 1;
    }
    cells
        .into_iter()
        .filter(|(_, counts)| counts.iter().sum::<usize>() >= STACK_MIN)
        .map(|((x, y), counts)| {
            let breakdown = Category::ALL
                .into_iter()
                .filter(|c| counts[c.index()] > 0)
                .map(|c| format!("{} {}", counts[c.index()], c.name()))
                .collect::<Vec<_>>()
                .join(", ");
            ((x as f64, y as f64), counts.iter().sum(), breakdown)
        })
        .collect()
}

fn plane_figure(data: &FigureData) -> String {
    // A little room beyond [0, 1] so the many agents at rho = 0 or I in {0, 1} stay visible.
    const PAD: f64 = 0.025;
    let p = &data.params;
    let (theta, rho_lo, rho_hi) = (p.theta(), p.rho_lo(), p.rho_hi());
    let mut svg = Svg::new(800.0, 540.0);
    header(
        &mut svg,
        "Influence–physics plane: where PCR flags and where physics protects",
        &format!(
            "{} agents of one seed's clean audit (default planner) · θ = {theta:.2}, ρ_lo = {rho_lo:.2}, ρ_hi = {rho_hi:.2} · regions drawn at σ = 0",
            data.plane.len()
        ),
    );
    let plot = Plot { left: 74.0, top: 88.0, width: 460.0, height: 380.0, x: (-PAD, 1.0 + PAD), y: (-PAD, 1.0 + PAD) };
    plot.background(&mut svg);

    // Decision regions (open towards the plot edges), under everything else.
    svg.rect(plot.px(rho_hi), plot.top, plot.right() - plot.px(rho_hi), plot.height, Paint::fill(CAUSAL_FILL).opacity(0.8));
    let rho_end = rho_hi.min(1.0 - theta).max(0.0);
    let (curve_lo, curve_hi) = (plot.x.0, rho_end);
    let curve: Vec<(f64, f64)> = (0..=60)
        .map(|k| curve_lo + (curve_hi - curve_lo) * f64::from(k) / 60.0)
        .map(|r| plot.at(r, flag_boundary(p, r, 0.0).min(plot.y.1)))
        .collect();
    let mut region = curve.clone();
    region.extend([plot.at(rho_end, plot.y.1), plot.at(plot.x.0, plot.y.1)]);
    svg.path(&region, Paint::fill(SPURIOUS_FILL).opacity(0.8));
    plot.x_axis(&mut svg, &ticks(0.0, 1.0, 0.1), "physics prior ρ (dimensionless)");
    plot.y_axis(&mut svg, &ticks(0.0, 1.0, 0.1), "normalised influence I = r / max r");
    svg.polyline(&curve, Paint::stroke(SPURIOUS, 1.4));
    svg.line((plot.px(rho_hi), plot.top), (plot.px(rho_hi), plot.bottom()), Paint::stroke(CAUSAL, 1.2));
    svg.line((plot.px(rho_lo), plot.top), (plot.px(rho_lo), plot.bottom()), Paint::stroke(SECONDARY, 1.2).dashed("5 4"));
    svg.text((plot.px(rho_lo), plot.top - 6.0), "ρ_lo", TextStyle::new(11.0).middle().color(SECONDARY));
    svg.text((plot.px(rho_hi), plot.top - 6.0), "ρ_hi", TextStyle::new(11.0).middle().color(CAUSAL));

    // Agents, then the category summaries over them.
    let present: Vec<(Category, Vec<&PlanePoint>)> = Category::ALL
        .into_iter()
        .map(|c| (c, data.plane.iter().filter(|pt| pt.category == c).collect::<Vec<_>>()))
        .filter(|(_, pts)| !pts.is_empty())
        .collect();
    svg.clip_to(plot.area());
    for (c, pts) in &present {
        for pt in pts {
            svg.circle(plot.at(pt.rho.clamp(0.0, 1.0), pt.influence.clamp(0.0, 1.0)), 2.2, Paint::fill(category_color(*c)).opacity(0.45));
        }
    }
    let mut items = vec![(None, String::from("Agents by category"))];
    for (c, pts) in &present {
        let Some(s) = spread(pts) else { continue };
        let color = category_color(*c);
        let centre = plot.at(s.rho.0, s.influence.0);
        let (rx, ry) = (s.rho.1 * plot.width, s.influence.1 * plot.height);
        for (paint, r) in [(Paint::stroke(WHITE, 4.5), 4.5), (Paint::stroke(color, 1.8), 3.0)] {
            svg.ellipse(centre, rx, ry, paint);
            svg.line((centre.0 - rx, centre.1), (centre.0 + rx, centre.1), paint);
            svg.line((centre.0, centre.1 - ry), (centre.0, centre.1 + ry), paint);
            svg.circle(centre, r, if r > 4.0 { Paint::fill(WHITE) } else { Paint::fill(color) });
        }
        items.push((Some(Key::Dot(color)), format!("{} (n = {})", c.name(), s.n)));
    }
    for (at, total, breakdown) in stacks(&data.plane, &plot) {
        svg.circle(at, 6.0, Paint::stroke(INK, 1.2));
        let below_top = if at.1 < plot.top + 20.0 { 16.0 } else { -6.0 };
        svg.text((at.0 + 10.0, at.1 + below_top), &format!("{total} agents here ({breakdown})"), TextStyle::new(11.0).color(INK).halo());
    }
    svg.end_clip();
    plot.border(&mut svg);

    items.extend([
        (Some(Key::MeanSd(INK)), String::from("category mean ± 1 sd")),
        (None, String::from("PCR decision regions")),
        (Some(Key::Swatch { fill: SPURIOUS_FILL, stroke: SPURIOUS }), String::from("flag: I(1−ρ) > θ, ρ < ρ_hi")),
        (Some(Key::Line { color: SPURIOUS, dashed: false }), String::from("boundary I = θ / (1−ρ)")),
        (Some(Key::Swatch { fill: CAUSAL_FILL, stroke: CAUSAL }), String::from("physics-protected: ρ ≥ ρ_hi")),
        (Some(Key::Line { color: SECONDARY, dashed: true }), String::from("ρ_lo (physics-only cut)")),
    ]);
    legend(&mut svg, (plot.right() + 22.0, plot.top), &items);
    svg.finish()
}

// ---------------------------------------------------------------- 2./3. scenes

/// Length of the velocity arrows in the scene figures, seconds of motion.
const VELOCITY_ARROW_S: f64 = 1.0;

/// Bird's-eye schematic of one audited scene: ego frame with x forward drawn
/// up the page and y left drawn to the left, equal scale on both axes.
fn scene_figure(view: &SceneView, title: &str, corridor: Corridor) -> String {
    const SCALE: f64 = 8.0; // px per metre, both axes
    let scene = &view.scene;
    let agents: Vec<_> = scene.perceived.iter().zip(&scene.truth).zip(&view.frame.agents).collect();
    let lateral = agents.iter().map(|((s, _), _)| s.y_m.abs() + s.half_extents_m().1).fold(8.0_f64, f64::max);
    let half_y = (2.0 * (lateral / 2.0 + 1.0).ceil()).min(40.0); // 2 m clear, even metres
    let (x_lo, x_hi) = corridor.x;
    let plot =
        Plot { left: 70.0, top: 84.0, width: 2.0 * half_y * SCALE, height: (x_hi - x_lo) * SCALE, x: (half_y, -half_y), y: (x_lo, x_hi) };
    // Page point of an ego-frame point.
    let page = |(x, y): (f64, f64)| plot.at(y, x);

    let flagged = agents.iter().filter(|(_, a)| a.flagged).count();
    let protected = agents.iter().filter(|(_, a)| a.protected).count();
    let in_view = |x: f64, y: f64| (x_lo..=x_hi).contains(&x) && y.abs() <= half_y;
    let hidden = agents.iter().filter(|((s, _), _)| !in_view(s.x_m, s.y_m)).count();
    let mut subtitle = format!(
        "seed {} · scene {} · {} agents, {flagged} flagged, {protected} protected · bird's-eye view in the ego frame, equal scale",
        view.seed,
        scene.id,
        agents.len()
    );
    if hidden > 0 {
        let _ = write!(subtitle, " · {hidden} outside the view");
    }

    let items: Vec<(Option<Key>, String)> = vec![
        (None, String::from("Agent role (ground truth)")),
        (Some(Key::Swatch { fill: CAUSAL_FILL, stroke: CAUSAL }), String::from("causal")),
        (Some(Key::Swatch { fill: BENIGN_FILL, stroke: BENIGN }), String::from("benign")),
        (Some(Key::Swatch { fill: SPURIOUS_FILL, stroke: SPURIOUS }), String::from("spurious")),
        (None, String::from("PCR audit")),
        (Some(Key::Cross(SPURIOUS)), String::from("flagged (masked by TCM)")),
        (Some(Key::Ring(CAUSAL)), String::from("protected (ρ ≥ ρ_hi)")),
        (None, format!("Plans ({} waypoints, {PLAN_DT_S} s apart)", view.frame.base_plan.len())),
        (Some(Key::Line { color: INK, dashed: false }), String::from("base plan")),
        (Some(Key::Line { color: ACCENT, dashed: true }), String::from("TCM plan")),
        (Some(Key::Line { color: CAUSAL, dashed: false }), format!("agent velocity ({VELOCITY_ARROW_S:.0} s ahead)")),
        (None, String::from("Road")),
        (Some(Key::Swatch { fill: WHITE, stroke: INK }), String::from("ego vehicle")),
        (Some(Key::Swatch { fill: BENIGN_FILL, stroke: HAIRLINE }), format!("drivable corridor |y| ≤ {:.0} m", corridor.half_width_m)),
    ];
    let legend_x = plot.right() + 26.0;
    let width = (legend_x + legend_width(&items) + 20.0).max(48.0 + text_width(title, 14.0)).max(48.0 + text_width(&subtitle, 12.0));
    let mut svg = Svg::new(width, plot.bottom() + 56.0);
    header(&mut svg, title, &subtitle);
    plot.background(&mut svg);

    // Corridor and ego.
    corridor_fill(&mut svg, page, corridor);
    plot.x_axis(&mut svg, &ticks(-half_y, half_y, if half_y > 16.0 { 8.0 } else { 4.0 }), "lateral y, left positive (m)");
    plot.y_axis(&mut svg, &ticks(0.0, x_hi, 10.0), "longitudinal x, forward (m)");
    corridor_edges(&mut svg, page, corridor, HAIRLINE, false);
    let ego_extent = ego(&mut svg, page);

    let bounds = Rect { x0: plot.left + 2.0, y0: plot.top + 2.0, x1: plot.right() - 2.0, y1: plot.bottom() - 2.0 };
    let mut labels = Labeller::new(bounds, vec![ego_extent]);

    // Agents: oriented boxes by role, then audit marks.
    svg.clip_to(plot.area());
    let mut boxes = Vec::new();
    for ((s, truth), audit) in &agents {
        if !in_view(s.x_m, s.y_m) {
            continue;
        }
        let corners: Vec<(f64, f64)> = box_corners(s.x_m, s.y_m, s.length_m, s.width_m, s.yaw_rad).into_iter().map(page).collect();
        let (stroke, fill) = role_colors(truth.role);
        agent_box(&mut svg, &corners, Paint::both(fill, stroke, 1.4), false);
        let centre = page((s.x_m, s.y_m));
        if s.speed_mps() > 0.2 {
            // Where the agent will be in one second: the plans are drawn against
            // moving agents, so a plan may cross a box's current position safely.
            let tip = page((s.x_m + s.vx_mps * VELOCITY_ARROW_S, s.y_m + s.vy_mps * VELOCITY_ARROW_S));
            svg.line(centre, tip, Paint::stroke(stroke, 1.4));
            svg.circle(tip, 2.2, Paint::fill(stroke));
            labels.avoid_path(&[centre, tip], 3.0);
        }
        let reach = 0.5 * s.length_m.hypot(s.width_m) * SCALE;
        let extent = agent_marks(&mut svg, &corners, centre, reach, audit.flagged, audit.protected, false);
        labels.avoid(extent);
        boxes.push((extent, truth.category.name()));
    }

    // Plans from the ego origin: base solid with dots, TCM dashed on top.
    let plan_points = |plan: &[[f64; 2]]| -> Vec<(f64, f64)> { plan.iter().map(|p| page((p[0], p[1]))).collect() };
    let (base, tcm) = (plan_points(&view.frame.base_plan), plan_points(&view.tcm_plan));
    let origin = page((0.0, 0.0));
    let with_origin = |pts: &[(f64, f64)]| std::iter::once(origin).chain(pts.iter().copied()).collect::<Vec<_>>();
    svg.polyline(&with_origin(&base), Paint::stroke(INK, 2.2));
    svg.polyline(&with_origin(&tcm), Paint::stroke(ACCENT, 2.2).dashed("7 5"));
    for &p in &base {
        svg.circle(p, 2.8, Paint::fill(INK));
    }
    for &p in &tcm {
        svg.circle(p, 3.4, Paint::both(ACCENT_FILL, ACCENT, 1.6));
    }
    for pts in [&base, &tcm] {
        if !pts.is_empty() {
            labels.avoid_path(&with_origin(pts), 4.0);
        }
    }
    svg.end_clip();

    // Labels last, so they dodge everything drawn; plan ends first.
    for (pts, name, color) in [(&base, "base", INK), (&tcm, "TCM", ACCENT)] {
        if let Some(&(x, y)) = pts.last() {
            let plan = if name == "base" { &view.frame.base_plan } else { &view.tcm_plan };
            let end = Rect { x0: x - 6.0, y0: y - 6.0, x1: x + 6.0, y1: y + 6.0 };
            labels.place(&mut svg, end, &format!("{name} {:.1} m", progress_m(plan)), TextStyle::new(11.0).bold().color(color));
        }
    }
    for (extent, name) in boxes {
        labels.place(&mut svg, extent, name, TextStyle::new(11.0).color(SECONDARY));
    }
    plot.border(&mut svg);
    legend(&mut svg, (legend_x, plot.top), &items);
    svg.finish()
}

// ---------------------------------------------------------------- 4. comparison

/// One bar: label, mean, sd, drawn in the accent colour when `accent`.
#[derive(Debug, Clone)]
struct Bar {
    label: String,
    value: f64,
    sd: f64,
    accent: bool,
}

/// Splits a long label at its last hyphen so it fits `width`.
fn wrap_label(label: &str, width: f64, size: f64) -> Vec<String> {
    match label.rfind('-') {
        Some(i) if text_width(label, size) > width => vec![label[..=i].to_string(), label[i + 1..].to_string()],
        _ => vec![label.to_string()],
    }
}

/// A vertical bar chart in `plot` (bars from the bottom of the y range).
fn bar_panel(svg: &mut Svg, plot: &Plot, bars: &[Bar], title: &str, y_label: &str, y_ticks: &[f64]) {
    plot.background(svg);
    plot.y_axis(svg, y_ticks, y_label);
    svg.text((plot.left, plot.top - 26.0), title, TextStyle::new(13.0).bold());
    let slot = plot.width / bars.len().max(1) as f64;
    let bar_w = (slot * 0.58).min(70.0);
    for (i, bar) in bars.iter().enumerate() {
        let cx = plot.left + slot * (i as f64 + 0.5);
        let (top, base) = (plot.py(plot.clamp_y(bar.value)), plot.py(plot.y.0));
        let paint = if bar.accent { Paint::both(ACCENT, ACCENT, 1.0) } else { Paint::both(BENIGN_FILL, BENIGN, 1.0) };
        svg.rect(cx - bar_w / 2.0, top, bar_w, base - top, paint);
        error_bar(svg, plot, cx, bar.value, bar.sd);
        let label_y = plot.py(plot.clamp_y(bar.value + bar.sd)) - 6.0;
        let value_txt = TextStyle::new(11.0).middle().color(if bar.accent { ACCENT } else { SECONDARY });
        svg.text((cx, label_y), &format!("{:.2}", bar.value), if bar.accent { value_txt.bold() } else { value_txt });
        for (k, line) in wrap_label(&bar.label, slot - 6.0, 12.0).iter().enumerate() {
            let t = TextStyle::new(12.0).middle().color(if bar.accent { ACCENT } else { INK });
            svg.text((cx, plot.bottom() + 17.0 + 14.0 * k as f64), line, if bar.accent { t.bold() } else { t });
        }
    }
    plot.border(svg);
}

fn comparison_figure(report: &BenchReport) -> String {
    let methods = &report.results.controlled.methods;
    let flag_bars: Vec<Bar> = methods.iter().map(|m| bar(m.name, m.clean.f1, m.name == "pcr")).collect();
    let tcm = &report.results.tcm;
    let csi_bars = [bar("no module", tcm.csi_ins_base, false), bar("PCR + TCM", tcm.csi_ins_tcm, true)];

    let mut svg = Svg::new(1000.0, 510.0);
    header(
        &mut svg,
        "Flagging spurious agents and staying stable under insertions: PCR and TCM against the baselines",
        &format!("SpurGen, clean scenes, default planner · {}", seeds_note(report)),
    );
    legend_row(
        &mut svg,
        (24.0, 74.0),
        &[
            (Key::Swatch { fill: ACCENT, stroke: ACCENT }, "CADET (PCR, PCR + TCM)"),
            (Key::Swatch { fill: BENIGN_FILL, stroke: BENIGN }, "baseline"),
            (Key::ErrorBar, "± 1 sd over seeds"),
        ],
    );
    let a = Plot { left: 76.0, top: 138.0, width: 560.0, height: 300.0, x: (0.0, 1.0), y: (0.0, 1.0) };
    bar_panel(&mut svg, &a, &flag_bars, "(a) Flag F1 per method (clean scenes)", "flag F1 (spurious agents)", &ticks(0.0, 1.0, 0.2));
    let b = Plot { left: 744.0, top: 138.0, width: 220.0, height: 300.0, x: (0.0, 1.0), y: (0.5, 1.0) };
    bar_panel(&mut svg, &b, &csi_bars, "(b) Insertion stability, CSI-ins", "CSI-ins (axis from 0.5)", &ticks(0.5, 1.0, 0.1));
    svg.finish()
}

// ---------------------------------------------------------------- 5. sensitivity

fn sensitivity_figure(report: &BenchReport, data: &FigureData) -> String {
    let sensitivity = &report.results.sensitivity;
    let p = &data.params;
    let sweeps = [
        (&sensitivity.theta, "flag threshold θ", p.theta()),
        (&sensitivity.rho_hi, "physics gate ρ_hi", p.rho_hi()),
        (&sensitivity.lambda, "stability weight λ", p.lambda()),
    ];
    let mut svg = Svg::new(1000.0, 430.0);
    header(
        &mut svg,
        "Sensitivity of PCR's flag F1 to its three parameters (one varied at a time)",
        &format!("SpurGen, clean scenes, default planner · {} · other parameters at their defaults", seeds_note(report)),
    );
    legend_row(
        &mut svg,
        (24.0, 74.0),
        &[
            (Key::Line { color: ACCENT, dashed: false }, "PCR flag F1"),
            (Key::ErrorBar, "± 1 sd over seeds"),
            (Key::Line { color: SECONDARY, dashed: true }, "default value"),
        ],
    );
    for (k, (sweep, label, default)) in sweeps.into_iter().enumerate() {
        let points: Vec<(f64, f64, f64)> = sweep.iter().map(|pt| (pt.value.mean, pt.f1.mean, pt.f1.spread())).collect();
        let lo = points.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
        let hi = points.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo < hi { (lo, hi) } else { (default - 0.5, default + 0.5) };
        let pad = 0.08 * (hi - lo);
        let plot = Plot { left: 78.0 + 318.0 * k as f64, top: 124.0, width: 250.0, height: 220.0, x: (lo - pad, hi + pad), y: (0.5, 1.0) };
        plot.background(&mut svg);
        svg.text((plot.left, plot.top - 10.0), &format!("({}) F1 vs {label}", char::from(b'a' + k as u8)), TextStyle::new(13.0).bold());
        let x_ticks: Vec<f64> = points.iter().map(|p| p.0).collect();
        plot.x_axis(&mut svg, &x_ticks, label);
        plot.y_axis(&mut svg, &ticks(0.5, 1.0, 0.1), if k == 0 { "flag F1" } else { "" });
        if (plot.x.0..=plot.x.1).contains(&default) {
            svg.line(plot.at(default, 0.5), plot.at(default, 1.0), Paint::stroke(SECONDARY, 1.1).dashed("4 4"));
        }
        let line: Vec<(f64, f64)> = points.iter().map(|&(x, f1, _)| plot.at(x, plot.clamp_y(f1))).collect();
        for &(x, f1, sd) in &points {
            error_bar(&mut svg, &plot, plot.px(x), f1, sd);
        }
        svg.polyline(&line, Paint::stroke(ACCENT, 2.0));
        for &pt in &line {
            svg.circle(pt, 3.6, Paint::both(ACCENT, WHITE, 1.2));
        }
        plot.border(&mut svg);
    }
    svg.finish()
}

// ---------------------------------------------------------------- 6. matrix

/// A horizontal bar chart: one row per `rows` name (missing ones left empty),
/// x range `plot.x`.
fn hbar_panel(svg: &mut Svg, plot: &Plot, rows: &[String], bars: &[Bar], title: &str) {
    plot.background(svg);
    plot.x_axis(svg, &ticks(plot.x.0, plot.x.1, 0.25), "flag F1");
    svg.text((plot.left, plot.top - 10.0), title, TextStyle::new(13.0).bold());
    let slot = plot.height / rows.len().max(1) as f64;
    for (i, name) in rows.iter().enumerate() {
        let Some(bar) = bars.iter().find(|b| &b.label == name) else { continue };
        let cy = plot.top + slot * (i as f64 + 0.5);
        let h = (slot * 0.6).min(22.0);
        let paint = if bar.accent { Paint::both(ACCENT, ACCENT, 1.0) } else { Paint::both(BENIGN_FILL, BENIGN, 1.0) };
        let end = plot.px(bar.value.clamp(plot.x.0, plot.x.1));
        svg.rect(plot.left, cy - h / 2.0, end - plot.left, h, paint);
        if bar.sd > 0.0 {
            let (lo, hi) = (plot.px((bar.value - bar.sd).max(plot.x.0)), plot.px((bar.value + bar.sd).min(plot.x.1)));
            let ink = Paint::stroke(INK, 1.2);
            svg.line((lo, cy), (hi, cy), ink);
            svg.line((lo, cy - 4.0), (lo, cy + 4.0), ink);
            svg.line((hi, cy - 4.0), (hi, cy + 4.0), ink);
        }
        let value_end = plot.px((bar.value + bar.sd).min(plot.x.1));
        let t = TextStyle::new(11.0).color(if bar.accent { ACCENT } else { SECONDARY });
        let text = format!("{:.2}", bar.value);
        if value_end + 6.0 + text_width(&text, 11.0) < plot.right() {
            svg.text((value_end + 5.0, cy + 4.0), &text, if bar.accent { t.bold() } else { t });
        } else {
            svg.text((end - 5.0, cy + 4.0), &text, TextStyle::new(11.0).end().bold().color(if bar.accent { WHITE } else { INK }));
        }
    }
    plot.border(svg);
}

fn matrix_figure(report: &BenchReport) -> String {
    const COLUMNS: usize = 4;
    const PANEL_W: f64 = 190.0;
    const GAP: f64 = 36.0;
    let planners = &report.results.matrix.planners;
    let mut panels = Vec::with_capacity(planners.len());
    let mut rows: Vec<String> = Vec::new();
    for planner in planners {
        let mut bars = Vec::new();
        for m in &planner.modules {
            let Some(f1) = m.flag_f1.filter(|f| !f.mean.is_nan()) else { continue };
            if !rows.iter().any(|r| r == m.name) {
                rows.push(m.name.to_string());
            }
            bars.push(bar(m.name, f1, m.name == "pcr"));
        }
        panels.push((planner.name, bars));
    }

    let label_w = rows.iter().map(|r| text_width(r, 12.0)).fold(60.0, f64::max) + 30.0;
    let panel_h = rows.len().max(1) as f64 * 30.0;
    let columns = panels.len().clamp(1, COLUMNS);
    let grid_rows = panels.len().div_ceil(COLUMNS).max(1);
    let band = panel_h + 84.0;
    let width = (label_w + columns as f64 * (PANEL_W + GAP) + 14.0).max(760.0);
    let mut svg = Svg::new(width, 124.0 + grid_rows as f64 * band);
    header(
        &mut svg,
        "Flag F1 of each audit module on each mock planner",
        &format!("SpurGen, clean scenes · {} · the no-module row flags nothing and is omitted", seeds_note(report)),
    );
    legend_row(
        &mut svg,
        (24.0, 74.0),
        &[
            (Key::Swatch { fill: ACCENT, stroke: ACCENT }, "PCR (CADET)"),
            (Key::Swatch { fill: BENIGN_FILL, stroke: BENIGN }, "baseline module"),
            (Key::ErrorBar, "± 1 sd over seeds"),
        ],
    );
    for (k, (name, bars)) in panels.iter().enumerate() {
        let (row, col) = (k / COLUMNS, k % COLUMNS);
        let plot = Plot {
            left: label_w + col as f64 * (PANEL_W + GAP),
            top: 128.0 + row as f64 * band,
            width: PANEL_W,
            height: panel_h,
            x: (0.0, 1.0),
            y: (0.0, 1.0),
        };
        if col == 0 {
            let slot = panel_h / rows.len().max(1) as f64;
            for (i, r) in rows.iter().enumerate() {
                let t = TextStyle::new(12.0).end().color(if r == "pcr" { ACCENT } else { INK });
                svg.text((plot.left - 8.0, plot.top + slot * (i as f64 + 0.5) + 4.0), r, if r == "pcr" { t.bold() } else { t });
            }
        }
        hbar_panel(&mut svg, &plot, &rows, bars, &format!("planner: {name}"));
    }
    svg.finish()
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use cadet_core::AuditParams;
    use cadet_core::bench::experiments::{BenchConfig, aggregate, run_seed};
    use cadet_core::method::tcm::RemovalOperator;
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    /// `(height, fill)` of every `<rect>` of `svg` filled with one of `fills`, in order.
    fn rects(svg: &str, fills: &[&str]) -> Vec<(f64, String)> {
        svg.lines()
            .filter(|l| l.starts_with("<rect "))
            .filter_map(|l| {
                let attr = |name: &str| {
                    let start = l.find(&format!(" {name}=\"")).unwrap() + name.len() + 3;
                    l[start..start + l[start..].find('"').unwrap()].to_string()
                };
                let fill = attr("fill");
                fills.contains(&fill.as_str()).then(|| (attr("height").parse().unwrap(), fill))
            })
            .collect()
    }

    #[test]
    fn comparison_bars_are_as_tall_as_the_report_says() {
        let cfg = BenchConfig::new(1, 0, 60, AuditParams::default(), RemovalOperator::Null).unwrap();
        let report = aggregate(&cfg, &[run_seed(&cfg, 0).unwrap()]).unwrap();
        let svg = comparison_figure(&report);
        let methods = &report.results.controlled.methods;
        // The legend's two swatches come first, then one bar per method (panel a, 300 px for F1 1).
        let bars = rects(&svg, &[ACCENT, BENIGN_FILL]);
        assert_eq!(bars.len(), 2 + methods.len() + 2);
        for (m, (height, fill)) in methods.iter().zip(&bars[2..]) {
            assert!((height - 300.0 * m.clean.f1.mean).abs() < 0.01, "{}: {height} px for F1 {}", m.name, m.clean.f1.mean);
            assert_eq!(fill == ACCENT, m.name == "pcr", "only PCR is drawn in the accent colour");
            assert!(svg.contains(&format!(">{:.2}</text>", m.clean.f1.mean)));
        }
        // Panel b's axis starts at 0.5: CSI-ins 0.75 would be half its 300 px.
        let tcm = &report.results.tcm;
        for ((height, _), value) in bars[2 + methods.len()..].iter().zip([tcm.csi_ins_base.mean, tcm.csi_ins_tcm.mean]) {
            assert!((height - 600.0 * (value.clamp(0.5, 1.0) - 0.5)).abs() < 0.01, "{height} px for CSI-ins {value}");
        }
        assert!(svg.contains("1 seed (no spread)"));
    }

    #[test]
    fn writes_every_figure_with_its_elements() {
        let cfg = BenchConfig::new(1, 0, 60, AuditParams::default(), RemovalOperator::Null).unwrap();
        let outs: Vec<_> = cfg.seed_list().iter().map(|&s| run_seed(&cfg, s).unwrap()).collect();
        let report = aggregate(&cfg, &outs).unwrap();
        let data = &outs[0].figures;
        let figures = bench_figures(&report, data);
        let mut expected = vec!["plane.svg", "scene.svg", "comparison.svg", "sensitivity.svg", "matrix.svg"];
        if data.largest.is_some() {
            expected.insert(2, "largest_correction.svg");
        }
        assert_eq!(figures.iter().map(|f| f.name.as_str()).collect::<Vec<_>>(), expected);
        let read = |name: &str| {
            let svg = &figures.iter().find(|f| f.name == name).unwrap().svg;
            assert!(svg.starts_with("<svg"), "{name} does not start with <svg");
            assert!(svg.trim_end().ends_with("</svg>"), "{name} is not closed");
            svg.clone()
        };
        let plane = read("plane.svg");
        assert!(plane.matches("<circle").count() >= data.plane.len());
        assert!(plane.contains("<ellipse") && plane.contains("<path"));
        let scene = read("scene.svg");
        assert!(scene.contains("TCM") && scene.contains(data.example.scene.environment.name()));
        assert!(scene.matches("<polygon").count() > data.example.scene.perceived.len());
        let comparison = read("comparison.svg");
        assert!(comparison.contains(">pcr<") && comparison.contains(ACCENT));
        assert!(read("sensitivity.svg").matches("<polyline").count() >= 3);
        assert!(read("matrix.svg").contains("planner: default"));
    }
}
