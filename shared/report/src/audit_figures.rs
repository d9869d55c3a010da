//! SVG figures of `cadet audit --out DIR` and of the server's runs: the
//! functional-sensitivity heatmap before and after TCM of the frames TCM
//! moved most (paper Fig. 9 (a, b)), the agents flagged by the
//! influence-only criterion and by PCR on the frames where they disagree
//! most (Fig. 8), and the internal effect of TCM (Fig. 9 (c), Sec. VI-F).
//!
//! Same look as the bench figures: both draw through [`crate::svg`] in the
//! colours of [`crate::palette`]. The corridor drawn is the one the audit's
//! physics prior used.

use std::fmt::Write as _;

use cadet_core::AuditParams;
use cadet_core::geometry::box_corners;
use cadet_core::method::correction::PlanCorrection;
use cadet_core::method::physics::PhysicsParams;
use cadet_core::record::{AgentRecord, FrameRecord, Internal, Summary};

use crate::Figure;
use crate::palette::{
    ACCENT, ACCENT_FILL, BENIGN, BENIGN_FILL, CAUSAL, CAUSAL_FILL, HAIRLINE, INK, PANEL, SECONDARY, SPURIOUS, SPURIOUS_FILL, WHITE,
    rho_colors,
};
use crate::svg::{
    Corridor, Key, Labeller, Paint, Rect, Svg, TextStyle, agent_box, agent_marks, corridor_edges, corridor_fill, ego, header, legend,
    legend_height, legend_row, legend_width, text_width, ticks,
};

// ---------------------------------------------------------------- entry point

/// The audit figures, in order: `sensitivity_{k}.svg` per record of
/// `affected`, `flags_{k}.svg` per record of `disagreeing`, then `internal.svg`.
pub fn audit_figures(
    affected: &[FrameRecord],
    disagreeing: &[FrameRecord],
    summary: &Summary,
    params: &AuditParams,
    physics: &PhysicsParams,
) -> Vec<Figure> {
    let lane = physics.config().lane_half_width_m;
    let mut figures = Vec::with_capacity(affected.len() + disagreeing.len() + 1);
    for (k, record) in affected.iter().enumerate() {
        figures.push(Figure::new(format!("sensitivity_{k}.svg"), sensitivity_figure(record, params, lane)));
    }
    for (k, record) in disagreeing.iter().enumerate() {
        figures.push(Figure::new(format!("flags_{k}.svg"), flags_figure(record, params, lane)));
    }
    figures.push(Figure::new("internal.svg", internal_figure(summary, params)));
    figures
}

/// How far TCM moved the plan's final waypoint, metres.
fn final_displacement_m(base: &[[f64; 2]], tcm: &[[f64; 2]]) -> f64 {
    PlanCorrection::between(base, tcm).final_displacement_m
}

// ---------------------------------------------------------------- header and axes

/// Width a figure needs for its header (generous: ids are digit-heavy, the title bold).
fn header_width(title: &str, subtitle: &str) -> f64 {
    (48.0 + bold_width(title, 14.0)).max(48.0 + 1.06 * text_width(subtitle, 12.0))
}

/// Width of a bold title of `size` px: wider than [`text_width`]'s regular estimate.
fn bold_width(s: &str, size: f64) -> f64 {
    1.12 * text_width(s, size)
}

/// Decimals that tell ticks `step` apart.
fn step_decimals(step: f64) -> usize {
    if step >= 1.0 - 1e-9 {
        0
    } else if step >= 0.1 - 1e-9 {
        1
    } else if step >= 0.01 - 1e-9 {
        2
    } else {
        3
    }
}

/// The smallest "nice" value (mantissa in `mantissas`, times a power of ten) >= `v` (> 0).
fn nice_ceil(v: f64, mantissas: &[f64]) -> f64 {
    let magnitude = 10_f64.powf(v.log10().floor());
    mantissas.iter().map(|m| m * magnitude).find(|&c| c >= v * (1.0 - 1e-9)).unwrap_or(10.0 * magnitude)
}

/// Axis maximum >= `v` and the smallest nice tick step that divides it into at most five.
fn nice_axis(v: f64) -> (f64, f64) {
    let hi = nice_ceil(v.max(1e-6), &[1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0]);
    let magnitude = 10_f64.powf((hi / 5.0).log10().floor());
    let divides = |step: f64| {
        let n = hi / step;
        n <= 5.0 + 1e-9 && (n - n.round()).abs() < 1e-6
    };
    let step = [1.0, 2.0, 2.5, 5.0, 10.0, 20.0].iter().map(|m| m * magnitude).find(|&s| divides(s)).unwrap_or(hi);
    (hi, step)
}

/// A relative plan change with the decimals its size needs.
fn fmt_value(v: f64) -> String {
    if v < 0.0995 { format!("{v:.3}") } else { format!("{v:.2}") }
}

// ---------------------------------------------------------------- bird's-eye view

/// Pixels per metre, both axes, of a view of the least extent (as the bench scenes).
const SCALE: f64 = 8.0;
/// The least longitudinal extent of a view, metres: SpurGen's and a
/// nuScenes-style frame's agents and plans fit it.
const VIEW_X_M: (f64, f64) = (-10.0, 60.0);
/// The most a view grows along x to take in a frame's agents and plans,
/// metres: a highway frame's perception (150 m ahead, 30 m behind) and a 3 s
/// plan at motorway speed fit it; agents beyond stay out ("k outside the view").
const VIEW_X_LIMIT_M: (f64, f64) = (-50.0, 200.0);
/// The scales a longer view steps down through, pixels per metre, and the
/// panel height it keeps within: a 200 m highway view is 4 px/m, 800 px.
const SCALES: [f64; 5] = [8.0, 6.0, 5.0, 4.0, 3.0];
const PANEL_H_MAX: f64 = 800.0;
/// Lateral half-width of the view: fitted to the agents within these bounds, metres.
const HALF_Y_M: (f64, f64) = (10.0, 25.0);
/// The least panel width, pixels (the width of the least view at [`SCALE`]):
/// room for the plans' labels when a long view has a small scale.
const PANEL_W_MIN: f64 = 2.0 * HALF_Y_M.0 * SCALE;

/// One bird's-eye panel: ego frame with x forward drawn up the page and y
/// left drawn to the left, equal scale on both axes; the corridor drawn is
/// `|y| <= lane_half_width_m`.
#[derive(Debug, Clone, Copy)]
struct View {
    left: f64,
    top: f64,
    half_y: f64,
    /// Longitudinal extent, metres (behind, ahead).
    x_m: (f64, f64),
    /// Pixels per metre, both axes.
    scale: f64,
    lane_half_width_m: f64,
}

impl View {
    /// A panel at (left, top) just large enough for the frame's agents and
    /// plans: along x, [`VIEW_X_M`] grown in 10 m steps up to
    /// [`VIEW_X_LIMIT_M`], at the largest of [`SCALES`] that keeps it within
    /// [`PANEL_H_MAX`]; across, as wide as the agents in that extent need.
    fn fitted(record: &FrameRecord, left: f64, top: f64, lane_half_width_m: f64) -> Self {
        let reach = |a: &AgentRecord| 0.5 * a.length_m.hypot(a.width_m);
        let plans = || [&record.plan_base, &record.plan_tcm, &record.plan_influence_tcm].into_iter().chain(&record.gt_plan).flatten();
        let limit = |x: f64| (VIEW_X_LIMIT_M.0..=VIEW_X_LIMIT_M.1).contains(&x);
        let along = record
            .agents
            .iter()
            .filter(|a| limit(a.x_m))
            .flat_map(|a| [a.x_m - reach(a), a.x_m + reach(a)])
            .chain(plans().map(|p| p[0]))
            .filter(|x| x.is_finite());
        let (lo, hi) = along.fold(VIEW_X_M, |(lo, hi), x| (lo.min(x), hi.max(x)));
        let x_m = (((lo / 10.0).floor() * 10.0).max(VIEW_X_LIMIT_M.0), ((hi / 10.0).ceil() * 10.0).min(VIEW_X_LIMIT_M.1));
        let span_m = x_m.1 - x_m.0;
        let scale = SCALES.into_iter().find(|s| s * span_m <= PANEL_H_MAX).unwrap_or(SCALES[SCALES.len() - 1]);
        let in_x = |x: f64| (x_m.0..=x_m.1).contains(&x);
        let agents = record.agents.iter().filter(|a| in_x(a.x_m)).map(|a| a.y_m.abs() + reach(a));
        let lateral = agents.chain(plans().map(|p| p[1].abs())).fold(0.0_f64, f64::max);
        let even_m = |m: f64| 2.0 * (m / 2.0).ceil();
        let half_y = even_m(lateral + 2.0).clamp(HALF_Y_M.0, HALF_Y_M.1).max(even_m(0.5 * PANEL_W_MIN / scale)); // 2 m clear
        Self { left, top, half_y, x_m, scale, lane_half_width_m }
    }
    fn width(&self) -> f64 {
        2.0 * self.half_y * self.scale
    }
    fn height(&self) -> f64 {
        (self.x_m.1 - self.x_m.0) * self.scale
    }
    fn right(&self) -> f64 {
        self.left + self.width()
    }
    fn bottom(&self) -> f64 {
        self.top + self.height()
    }
    /// The same view `dx` pixels to the right.
    fn shifted(self, dx: f64) -> Self {
        Self { left: self.left + dx, ..self }
    }
    /// Page point of an ego-frame point.
    fn page(&self, (x, y): (f64, f64)) -> (f64, f64) {
        (self.left + (self.half_y - y) * self.scale, self.top + (self.x_m.1 - x) * self.scale)
    }
    fn contains(&self, a: &AgentRecord) -> bool {
        (self.x_m.0..=self.x_m.1).contains(&a.x_m) && a.y_m.abs() <= self.half_y
    }
    fn area(&self) -> (f64, f64, f64, f64) {
        (self.left, self.top, self.width(), self.height())
    }
    fn corridor(&self) -> Corridor {
        Corridor { half_width_m: self.lane_half_width_m, x: self.x_m }
    }
    fn labeller(&self, ego: Rect) -> Labeller {
        Labeller::new(Rect { x0: self.left + 2.0, y0: self.top + 2.0, x1: self.right() - 2.0, y1: self.bottom() - 2.0 }, vec![ego])
    }
}

/// Panel background, grid, tick labels and (when `fill_corridor`) the
/// corridor fill: everything under the data. Longitudinal labels only when
/// `y_labels` (the left panel).
fn road_under(svg: &mut Svg, view: &View, title: &str, fill_corridor: bool, y_labels: bool) {
    svg.rect(view.left, view.top, view.width(), view.height(), Paint::fill(PANEL));
    if !title.is_empty() {
        svg.text((view.left, view.top - 10.0), title, TextStyle::new(13.0).bold());
    }
    let grid = Paint::stroke(HAIRLINE, 0.6).opacity(0.7);
    let step = if view.half_y > 12.0 { 10.0 } else { 5.0 };
    let first = -(view.half_y / step).floor() * step;
    for t in ticks(first, -first, step) {
        let (x, _) = view.page((0.0, t));
        svg.line((x, view.top), (x, view.bottom()), grid);
        svg.text((x, view.bottom() + 15.0), &format!("{t:.0}"), TextStyle::new(11.0).middle().color(SECONDARY));
    }
    svg.text((view.left + view.width() / 2.0, view.bottom() + 34.0), "lateral y, left positive (m)", TextStyle::new(12.0).middle());
    // Grid lines at least 40 px apart.
    let step_x = if view.scale * 10.0 >= 40.0 { 10.0 } else { 20.0 };
    for t in ticks(view.x_m.0, view.x_m.1, step_x) {
        let (_, y) = view.page((t, 0.0));
        svg.line((view.left, y), (view.right(), y), grid);
        if y_labels {
            svg.text((view.left - 6.0, y + 4.0), &format!("{t:.0}"), TextStyle::new(11.0).end().color(SECONDARY));
        }
    }
    if y_labels {
        svg.text(
            (view.left - 36.0, view.top + view.height() / 2.0),
            "longitudinal x, forward (m)",
            TextStyle::new(12.0).middle().vertical(),
        );
    }
    if fill_corridor {
        corridor_fill(svg, |p| view.page(p), view.corridor());
    }
}

/// The corridor edges and the ego vehicle over the data (cased, for the
/// heatmap); returns the ego's page extent.
fn road_over(svg: &mut Svg, view: &View) -> Rect {
    corridor_edges(svg, |p| view.page(p), view.corridor(), SECONDARY, true);
    ego(svg, |p| view.page(p))
}

/// An agent's oriented box with its audit marks (amber cross when `crossed`,
/// green ring when `ringed`), cased for the heatmap; returns the page extent
/// of what was drawn.
fn draw_agent(svg: &mut Svg, view: &View, a: &AgentRecord, box_paint: Paint, crossed: bool, ringed: bool) -> Rect {
    let corners: Vec<(f64, f64)> = box_corners(a.x_m, a.y_m, a.length_m, a.width_m, a.yaw_rad).into_iter().map(|p| view.page(p)).collect();
    agent_box(svg, &corners, box_paint, true);
    let centre = view.page((a.x_m, a.y_m));
    let reach = 0.5 * a.length_m.hypot(a.width_m) * view.scale;
    agent_marks(svg, &corners, centre, reach, crossed, ringed, true)
}

/// A plan from the ego origin: solid ink with dots, or (`tcm`) dashed accent
/// with hollow dots; a white casing keeps it legible over the heatmap.
/// Registers its extent with `labels` and labels its end with `name`.
fn draw_plan(svg: &mut Svg, view: &View, plan: &[[f64; 2]], tcm: bool, name: &str, labels: &mut Labeller) {
    if plan.is_empty() {
        return;
    }
    let points = plan_points(view, plan);
    svg.polyline(&points, Paint::stroke(WHITE, 5.0).opacity(0.85));
    let color = if tcm { ACCENT } else { INK };
    let line = Paint::stroke(color, 2.2);
    svg.polyline(&points, if tcm { line.dashed("7 5") } else { line });
    for &p in &points[1..] {
        if tcm {
            svg.circle(p, 3.4, Paint::both(ACCENT_FILL, ACCENT, 1.6));
        } else {
            svg.circle(p, 2.8, Paint::fill(INK));
        }
    }
    labels.avoid_path(&points, 4.0);
    if let Some(&(x, y)) = points.last() {
        let end = Rect { x0: x - 6.0, y0: y - 6.0, x1: x + 6.0, y1: y + 6.0 };
        labels.place(svg, end, name, TextStyle::new(11.0).bold().color(color).halo());
    }
}

/// A plan's page points, from the ego origin.
fn plan_points(view: &View, plan: &[[f64; 2]]) -> Vec<(f64, f64)> {
    std::iter::once((0.0, 0.0)).chain(plan.iter().map(|p| (p[0], p[1]))).map(|p| view.page(p)).collect()
}

/// The gap between a figure's two panels, pixels: 32, or as much more as
/// the left panel's title (13 px bold) needs to end before the right one's
/// begins (a narrow view, as a highway frame's at a small scale).
fn panel_gap(left: &View, left_title: &str) -> f64 {
    (bold_width(left_title, 13.0) + 12.0 - left.width()).max(32.0)
}

/// "k outside the view" for a subtitle, or nothing.
fn hidden_note(view: &View, record: &FrameRecord) -> String {
    match record.agents.iter().filter(|a| !view.contains(a)).count() {
        0 => String::new(),
        n => format!(" · {n} outside the view"),
    }
}

// ---------------------------------------------------------------- heatmap

/// Side of one heatmap cell, pixels (0.5 m at [`SCALE`]).
const CELL_PX: f64 = 4.0;
/// Smallest splat sigma, metres (larger boxes spread wider).
const SIGMA_MIN_M: f64 = 2.5;
/// Colour levels of the heatmap; a cell below half a level is not drawn.
const LEVELS: usize = 48;

/// The sensitivity field of one panel on a grid of [`CELL_PX`] cells, row 0 at the far end.
#[derive(Debug)]
struct HeatGrid {
    cols: usize,
    values: Vec<f64>,
}

impl HeatGrid {
    /// Each agent an oriented Gaussian (sigma the larger of [`SIGMA_MIN_M`]
    /// and half its box along each axis) of height `amplitude(agent)`, summed.
    fn splat(view: &View, agents: &[AgentRecord], amplitude: impl Fn(&AgentRecord) -> f64) -> Self {
        let cell_m = CELL_PX / view.scale;
        let rows = (view.height() / CELL_PX).round() as usize;
        let cols = (view.width() / CELL_PX).round() as usize;
        let blobs: Vec<_> = agents
            .iter()
            .map(|a| {
                let (sin, cos) = a.yaw_rad.sin_cos();
                let (sl, sw) = ((0.5 * a.length_m).max(SIGMA_MIN_M), (0.5 * a.width_m).max(SIGMA_MIN_M));
                (a.x_m, a.y_m, sin, cos, sl, sw, amplitude(a).max(0.0))
            })
            .filter(|b| b.6 > 0.0)
            .collect();
        let mut values = vec![0.0; rows * cols];
        for (i, row) in values.chunks_mut(cols).enumerate() {
            let x = view.x_m.1 - (i as f64 + 0.5) * cell_m;
            for (j, v) in row.iter_mut().enumerate() {
                let y = view.half_y - (j as f64 + 0.5) * cell_m;
                *v = blobs
                    .iter()
                    .map(|&(bx, by, sin, cos, sl, sw, amp)| {
                        let (dx, dy) = (x - bx, y - by);
                        let (along, across) = (dx * cos + dy * sin, -dx * sin + dy * cos);
                        amp * (-0.5 * ((along / sl).powi(2) + (across / sw).powi(2))).exp()
                    })
                    .sum();
            }
        }
        Self { cols, values }
    }
    fn max(&self) -> f64 {
        self.values.iter().copied().fold(0.0, f64::max)
    }
    /// The grid as one crisp path per colour level, merging runs of equal
    /// level along each row (keeps the file small: whole pixels, as the
    /// panels sit on whole pixels and a cell is 4 px).
    fn draw(&self, svg: &mut Svg, view: &View, vmax: f64, colors: &[String]) {
        let cell = CELL_PX;
        let level = |v: f64| ((v / vmax).clamp(0.0, 1.0) * LEVELS as f64).round() as usize;
        let mut paths = vec![String::new(); LEVELS + 1];
        for (i, row) in self.values.chunks(self.cols).enumerate() {
            let mut col = 0;
            while col < row.len() {
                let lvl = level(row[col]);
                let run = row[col..].iter().take_while(|&&v| level(v) == lvl).count();
                if lvl > 0 {
                    let (px, py) = (view.left + col as f64 * cell, view.top + i as f64 * cell);
                    let run_w = run as f64 * cell;
                    let _ = write!(paths[lvl], "M{px:.0} {py:.0}h{run_w:.0}v{cell:.0}h-{run_w:.0}z");
                }
                col += run;
            }
        }
        for (d, color) in paths.iter().zip(colors).skip(1) {
            if !d.is_empty() {
                svg.crisp_path(d, color);
            }
        }
    }
}

/// sRGB of the ramp's stops: [`WHITE`], [`ACCENT`], [`INK`].
const RAMP_STOPS: [[u8; 3]; 3] = [[0xFF, 0xFF, 0xFF], [0x2A, 0x5D, 0x8F], [0x14, 0x17, 0x1B]];

/// `LEVELS + 1` colours from white through the accent blue to ink,
/// interpolated in OKLab with the accent placed so lightness falls linearly:
/// equal steps of the value read as equal steps of darkness.
fn ramp_colors() -> Vec<String> {
    let [white, accent, ink] = RAMP_STOPS.map(oklab_of);
    let t_accent = (white[0] - accent[0]) / (white[0] - ink[0]);
    let mix = |a: [f64; 3], b: [f64; 3], u: f64| [0, 1, 2].map(|c| a[c] + (b[c] - a[c]) * u);
    (0..=LEVELS)
        .map(|k| {
            let t = k as f64 / LEVELS as f64;
            let lab = if t <= t_accent { mix(white, accent, t / t_accent) } else { mix(accent, ink, (t - t_accent) / (1.0 - t_accent)) };
            let [r, g, b] = srgb_of(lab);
            format!("#{r:02X}{g:02X}{b:02X}")
        })
        .collect()
}

/// OKLab of an sRGB colour (Björn Ottosson's reference matrices).
#[allow(
    clippy::unreadable_literal,
    clippy::many_single_char_names,
    reason = "the reference matrices and channel names as published, to compare digit by digit"
)]
fn oklab_of(rgb: [u8; 3]) -> [f64; 3] {
    let [r, g, b] = rgb.map(|c| {
        let c = f64::from(c) / 255.0;
        if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
    });
    let l = (0.4122214708 * r + 0.5363325363 * g + 0.0514459929 * b).cbrt();
    let m = (0.2119034982 * r + 0.6806995451 * g + 0.1073969566 * b).cbrt();
    let s = (0.0883024619 * r + 0.2817188376 * g + 0.6299787005 * b).cbrt();
    [
        0.2104542553 * l + 0.7936177850 * m - 0.0040720468 * s,
        1.9779984951 * l - 2.4285922050 * m + 0.4505937099 * s,
        0.0259040371 * l + 0.7827717662 * m - 0.8086757660 * s,
    ]
}

/// sRGB of an OKLab colour, clipped to the gamut.
#[allow(
    clippy::unreadable_literal,
    clippy::many_single_char_names,
    reason = "the reference matrices and channel names as published, to compare digit by digit"
)]
fn srgb_of([l, a, b]: [f64; 3]) -> [u8; 3] {
    let lc = (l + 0.3963377774 * a + 0.2158037573 * b).powi(3);
    let mc = (l - 0.1055613458 * a - 0.0638541728 * b).powi(3);
    let sc = (l - 0.0894841775 * a - 1.2914855480 * b).powi(3);
    [
        4.0767416621 * lc - 3.3077115913 * mc + 0.2309699292 * sc,
        -1.2684380046 * lc + 2.6097574011 * mc - 0.3413193965 * sc,
        -0.0041960863 * lc - 0.7034186147 * mc + 1.7076147010 * sc,
    ]
    .map(|c| {
        let c = c.clamp(0.0, 1.0);
        let v = if c <= 0.0031308 { 12.92 * c } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 };
        (v * 255.0).round() as u8
    })
}

/// A horizontal colour bar of `width` with its label above and ticks below,
/// top-left at (x, y); returns its bottom.
fn color_bar(svg: &mut Svg, (x, y): (f64, f64), width: f64, vmax: f64, step: f64, colors: &[String]) -> f64 {
    svg.text((x, y + 12.0), "relative plan change when ablated", TextStyle::new(12.0).bold().color(SECONDARY));
    let (top, h) = (y + 20.0, 12.0);
    let w = width / colors.len() as f64;
    for (k, c) in colors.iter().enumerate() {
        svg.push(format_args!(
            r#"<rect x="{:.2}" y="{top:.2}" width="{:.2}" height="{h:.2}" fill="{c}" shape-rendering="crispEdges"/>"#,
            x + k as f64 * w,
            w + 0.3
        ));
    }
    svg.rect(x, top, width, h, Paint::stroke(HAIRLINE, 1.0));
    let decimals = step_decimals(step);
    for t in ticks(0.0, vmax, step) {
        let tx = x + t / vmax * width;
        svg.line((tx, top + h), (tx, top + h + 4.0), Paint::stroke(SECONDARY, 1.0));
        svg.text((tx, top + h + 16.0), &format!("{t:.decimals$}"), TextStyle::new(11.0).middle().color(SECONDARY));
    }
    let note = format!("Gaussian splat per agent (σ ≥ {SIGMA_MIN_M} m),");
    svg.text((x, top + h + 36.0), &note, TextStyle::new(11.0).color(SECONDARY));
    svg.text((x, top + h + 50.0), "summed; one scale for both panels", TextStyle::new(11.0).color(SECONDARY));
    top + h + 50.0
}

// ---------------------------------------------------------------- 1. sensitivity

/// Sensitivity of an agent before TCM.
fn before_tcm(a: &AgentRecord) -> f64 {
    a.influence_rel
}

/// Sensitivity of an agent after TCM: 0 for the masked (flagged) agents.
fn after_tcm(a: &AgentRecord) -> f64 {
    if a.flagged { 0.0 } else { a.influence_rel_tcm.unwrap_or(0.0) }
}

/// Agents worth a value label: the most sensitive in either panel (at most
/// `MAX`, at least a tenth of the scale), in view.
fn sensitivity_labelled(view: &View, agents: &[AgentRecord], vmax: f64) -> Vec<usize> {
    const MAX: usize = 6;
    let mut order: Vec<(usize, f64)> =
        agents.iter().enumerate().filter(|(_, a)| view.contains(a)).map(|(i, a)| (i, before_tcm(a).max(after_tcm(a)))).collect();
    order.sort_by(|a, b| b.1.total_cmp(&a.1));
    order.into_iter().take(MAX).filter(|&(_, v)| v >= 0.1 * vmax).map(|(i, _)| i).collect()
}

fn sensitivity_figure(record: &FrameRecord, params: &AuditParams, lane_half_width_m: f64) -> String {
    let agents = &record.agents;
    let left = View::fitted(record, 78.0, 96.0, lane_half_width_m);
    let names = ["(a) Before TCM", "(b) After TCM: flagged agents masked"];
    let right = left.shifted(left.width() + panel_gap(&left, names[0]));
    let heat = [HeatGrid::splat(&left, agents, before_tcm), HeatGrid::splat(&right, agents, after_tcm)];
    let peak = heat.iter().map(HeatGrid::max).fold(0.0, f64::max);
    let (vmax, step) = nice_axis(if peak > 0.0 { peak } else { 0.01 });
    let colors = ramp_colors();
    let labelled = sensitivity_labelled(&left, agents, vmax);

    let flagged = agents.iter().filter(|a| a.flagged).count();
    let protected = agents.iter().filter(|a| a.protected).count();
    let change = final_displacement_m(&record.plan_base, &record.plan_tcm);
    let title = format!("Functional sensitivity before and after TCM — frame {} ({})", record.frame_id, record.environment);
    let subtitle = format!(
        "{} agents, {flagged} flagged, {protected} protected (ρ ≥ {:.2}) · plan change {change:.2} m (final waypoint, base vs TCM){}",
        agents.len(),
        params.rho_hi(),
        hidden_note(&left, record)
    );
    let items: Vec<(Option<Key>, String)> = vec![
        (None, String::from("PCR audit")),
        (Some(Key::Cross(SPURIOUS)), String::from("flagged (masked by TCM)")),
        (Some(Key::Ring(CAUSAL)), String::from("protected (ρ ≥ ρ_hi)")),
        (None, String::from("Plans")),
        (Some(Key::Line { color: INK, dashed: false }), String::from("base plan (left)")),
        (Some(Key::Line { color: ACCENT, dashed: true }), String::from("TCM plan (right)")),
        (None, String::from("Road")),
        (Some(Key::Swatch { fill: WHITE, stroke: INK }), String::from("ego vehicle")),
        (Some(Key::Line { color: SECONDARY, dashed: true }), format!("corridor |y| ≤ {lane_half_width_m:.0} m")),
    ];
    let legend_x = right.right() + 26.0;
    let legend_w = legend_width(&items).max(230.0);
    let width = (legend_x + legend_w + 20.0).max(header_width(&title, &subtitle));
    let mut svg = Svg::new(width, right.bottom() + 56.0);
    header(&mut svg, &title, &subtitle);

    let panels = [(left, names[0], false), (right, names[1], true)];
    for ((view, name, after), field) in panels.into_iter().zip(&heat) {
        road_under(&mut svg, &view, name, false, !after);
        field.draw(&mut svg, &view, vmax, &colors);
        let mut labels = view.labeller(road_over(&mut svg, &view));
        svg.clip_to(view.area());
        let box_paint = Paint::both(WHITE, INK, 1.3).fill_opacity(0.35);
        let mut extents = Vec::new();
        for (i, a) in agents.iter().enumerate().filter(|(_, a)| view.contains(a)) {
            let extent = draw_agent(&mut svg, &view, a, box_paint, a.flagged, a.protected);
            labels.avoid(extent);
            extents.push((i, extent));
        }
        if after {
            draw_plan(&mut svg, &view, &record.plan_tcm, true, "TCM", &mut labels);
        } else {
            draw_plan(&mut svg, &view, &record.plan_base, false, "base", &mut labels);
        }
        svg.end_clip();
        for (i, extent) in extents.into_iter().filter(|(i, _)| labelled.contains(i)) {
            let a = &agents[i];
            let value =
                if after && a.flagged { String::from("masked") } else { fmt_value(if after { after_tcm(a) } else { before_tcm(a) }) };
            labels.place_any(&mut svg, extent, &[&format!("{} {value}", a.class), &value], TextStyle::new(11.0).halo());
        }
        svg.rect(view.left, view.top, view.width(), view.height(), Paint::stroke(HAIRLINE, 1.0));
    }
    legend(&mut svg, (legend_x, left.top), &items);
    color_bar(&mut svg, (legend_x, left.top + legend_height(&items) + 22.0), legend_w, vmax, step, &colors);
    svg.finish()
}

// ---------------------------------------------------------------- 2. flags

fn flags_figure(record: &FrameRecord, params: &AuditParams, lane_half_width_m: f64) -> String {
    const MAX_LABELS: usize = 10;
    let agents = &record.agents;
    let n_infl = agents.iter().filter(|a| a.flagged_influence_only).count();
    let n_pcr = agents.iter().filter(|a| a.flagged).count();
    let left = View::fitted(record, 78.0, 96.0, lane_half_width_m);
    let names = [format!("(a) Influence-only flags: {n_infl}"), format!("(b) PCR flags: {n_pcr}")];
    let right = left.shifted(left.width() + panel_gap(&left, &names[0]));
    let both = agents.iter().filter(|a| a.flagged && a.flagged_influence_only).count();
    let (rho_lo, rho_hi) = (params.rho_lo(), params.rho_hi());

    let title = format!("Agents flagged by each criterion — frame {}", record.frame_id);
    let subtitle = format!(
        "{} · {} agents · influence-only flags {n_infl}, PCR flags {n_pcr}, both {both} · θ = {:.2}, ρ_lo = {rho_lo:.2}, ρ_hi = {rho_hi:.2}{}",
        record.environment,
        agents.len(),
        params.theta(),
        hidden_note(&left, record)
    );
    let items: Vec<(Option<Key>, String)> = vec![
        (None, String::from("Physics prior ρ of the agent")),
        (Some(Key::Swatch { fill: CAUSAL_FILL, stroke: CAUSAL }), format!("ρ ≥ {rho_hi:.2}: physically plausible")),
        (Some(Key::Swatch { fill: BENIGN_FILL, stroke: BENIGN }), format!("{rho_lo:.2} ≤ ρ < {rho_hi:.2}")),
        (Some(Key::Swatch { fill: SPURIOUS_FILL, stroke: SPURIOUS }), format!("ρ < {rho_lo:.2}: physically implausible")),
        (None, String::from("Audit")),
        (Some(Key::Cross(SPURIOUS)), String::from("flagged by the panel's criterion")),
        (None, String::from("Plans")),
        (Some(Key::Line { color: INK, dashed: false }), String::from("base plan")),
        (Some(Key::Line { color: ACCENT, dashed: true }), String::from("TCM plan, that criterion's flags masked")),
        (None, String::from("Road")),
        (Some(Key::Swatch { fill: WHITE, stroke: INK }), String::from("ego vehicle")),
        (Some(Key::Swatch { fill: BENIGN_FILL, stroke: HAIRLINE }), format!("drivable corridor |y| ≤ {lane_half_width_m:.0} m")),
    ];
    let legend_x = right.right() + 26.0;
    let width = (legend_x + legend_width(&items) + 20.0).max(header_width(&title, &subtitle));
    let mut svg = Svg::new(width, right.bottom() + 56.0);
    header(&mut svg, &title, &subtitle);

    // Label the agents either criterion flags, in both panels, so they compare.
    let mut labelled: Vec<usize> =
        (0..agents.len()).filter(|&i| (agents[i].flagged || agents[i].flagged_influence_only) && left.contains(&agents[i])).collect();
    labelled.sort_by(|&i, &j| agents[j].influence_rel.total_cmp(&agents[i].influence_rel));
    labelled.truncate(MAX_LABELS);

    let [name_a, name_b] = names;
    let panels: [(View, String, bool, &[[f64; 2]]); 2] =
        [(left, name_a, false, &record.plan_influence_tcm), (right, name_b, true, &record.plan_tcm)];
    for (view, name, pcr, tcm_plan) in panels {
        road_under(&mut svg, &view, &name, true, !pcr);
        let mut labels = view.labeller(road_over(&mut svg, &view));
        svg.clip_to(view.area());
        let mut extents = Vec::new();
        for (i, a) in agents.iter().enumerate().filter(|(_, a)| view.contains(a)) {
            let (stroke, fill) = rho_colors(a.rho, params);
            let crossed = if pcr { a.flagged } else { a.flagged_influence_only };
            let extent = draw_agent(&mut svg, &view, a, Paint::both(fill, stroke, 1.4), crossed, false);
            labels.avoid(extent);
            extents.push((i, extent));
        }
        draw_plan(&mut svg, &view, &record.plan_base, false, "base", &mut labels);
        let change = final_displacement_m(&record.plan_base, tcm_plan);
        draw_plan(&mut svg, &view, tcm_plan, true, &format!("TCM (Δ {change:.1} m)"), &mut labels);
        svg.end_clip();
        for (i, extent) in extents.into_iter().filter(|(i, _)| labelled.contains(i)) {
            let a = &agents[i];
            let (full, short) = (format!("{} ρ {:.2}", a.class, a.rho), format!("ρ {:.2}", a.rho));
            labels.place_any(&mut svg, extent, &[&full, &short], TextStyle::new(11.0).color(SECONDARY).halo());
        }
        svg.rect(view.left, view.top, view.width(), view.height(), Paint::stroke(HAIRLINE, 1.0));
    }
    legend(&mut svg, (legend_x, left.top), &items);
    svg.finish()
}

// ---------------------------------------------------------------- 3. one frame, for a page

/// A frame's bird's-eye view for a page: the flags figure's PCR panel with
/// handles a page can find (`.agent[data-index]` with a tooltip,
/// `.mark-flag`, `.mark-protected`, `.mark-selected`, `.plan-base`,
/// `.plan-tcm`, `.plan-gt`, `.ego`).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameView {
    pub svg: String,
    pub width: f64,
    pub height: f64,
    /// Agents outside the view.
    pub hidden: usize,
    pub px_per_m: f64,
}

/// An agent's audit in words: the frame view's tooltip and a table's verdict.
pub fn agent_verdict(a: &AgentRecord) -> &'static str {
    if !a.audited {
        return "not audited (score below the minimum)";
    }
    match (a.flagged, a.protected, a.flagged_influence_only) {
        (true, _, _) => "PCR flag",
        (false, true, _) => "protected",
        (false, false, true) => "influence-only flag",
        (false, false, false) => "—",
    }
}

/// The bird's-eye view of `record` as the audit with `params` and
/// `physics` saw it: agents coloured by ρ, PCR flags crossed, protected
/// agents ringed, `selected` ringed in the accent colour, the logged
/// trajectory, the base plan and the PCR-TCM plan.
pub fn frame_view(record: &FrameRecord, params: &AuditParams, physics: &PhysicsParams, selected: Option<usize>) -> FrameView {
    let view = View::fitted(record, 48.0, 12.0, physics.config().lane_half_width_m);
    let (width, height) = (view.right() + 10.0, view.bottom() + 44.0);
    let mut svg = Svg::new(width, height);
    road_under(&mut svg, &view, "", true, true);
    corridor_edges(&mut svg, |p| view.page(p), view.corridor(), SECONDARY, true);
    svg.group("ego", None, Some("ego vehicle"));
    let mut labels = view.labeller(ego(&mut svg, |p| view.page(p)));
    svg.end_group();
    svg.clip_to(view.area());
    if let Some(gt) = record.gt_plan.as_deref() {
        svg.group("plan-gt", None, Some("logged trajectory"));
        svg.polyline(&plan_points(&view, gt), Paint::stroke(SECONDARY, 1.4).dashed("2 3"));
        svg.end_group();
    }
    let mut hidden = 0;
    for a in &record.agents {
        if !view.contains(a) {
            hidden += 1;
            continue;
        }
        let tip = if a.audited {
            format!("agent {} · {} · ρ {:.2} · I {:.2} · PCR {:.2} · {}", a.index, a.class, a.rho, a.influence, a.pcr, agent_verdict(a))
        } else {
            format!("agent {} · {} · score {:.2} · {}", a.index, a.class, a.score, agent_verdict(a))
        };
        svg.group(if a.audited { "agent" } else { "agent not-audited" }, Some(a.index), Some(&tip));
        let corners: Vec<(f64, f64)> =
            box_corners(a.x_m, a.y_m, a.length_m, a.width_m, a.yaw_rad).into_iter().map(|p| view.page(p)).collect();
        // Not audited: a dashed grey outline, so it reads as "in the scene, no verdict".
        let paint = if a.audited {
            let (stroke, fill) = rho_colors(a.rho, params);
            Paint::both(fill, stroke, 1.4)
        } else {
            Paint::stroke(SECONDARY, 1.2).dashed("2 2")
        };
        agent_box(&mut svg, &corners, paint, true);
        let centre = view.page((a.x_m, a.y_m));
        let reach = 0.5 * a.length_m.hypot(a.width_m) * view.scale;
        for (class, crossed, ringed) in [("mark-flag", a.flagged, false), ("mark-protected", false, a.protected)] {
            if crossed || ringed {
                svg.group(class, None, None);
                labels.avoid(agent_marks(&mut svg, &corners, centre, reach, crossed, ringed, true));
                svg.end_group();
            }
        }
        labels.avoid(Rect::around(&corners, 1.0));
        if selected == Some(a.index) {
            svg.group("mark-selected", None, None);
            svg.circle(centre, reach.max(5.0) + 10.0, Paint::stroke(ACCENT, 2.4).dashed("4 3"));
            svg.end_group();
        }
        svg.end_group();
    }
    for (class, plan, tcm) in [("plan-tcm", &record.plan_tcm, true), ("plan-base", &record.plan_base, false)] {
        let name = if tcm { format!("TCM (Δ {:.1} m)", final_displacement_m(&record.plan_base, plan)) } else { String::from("base") };
        svg.group(class, None, None);
        draw_plan(&mut svg, &view, plan, tcm, &name, &mut labels);
        svg.end_group();
    }
    svg.end_clip();
    svg.rect(view.left, view.top, view.width(), view.height(), Paint::stroke(HAIRLINE, 1.0));
    FrameView { svg: svg.finish(), width, height, hidden, px_per_m: view.scale }
}

// ---------------------------------------------------------------- 4. internal effect

/// One group of the internal-effect chart.
#[derive(Debug)]
struct Group {
    name: &'static str,
    detail: &'static str,
    n: usize,
    before: f64,
    /// `None`: no after value, for `missing`'s reason.
    after: Option<f64>,
    missing: Missing,
}

/// Why a group has no after value.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Missing {
    /// The flagged agents: TCM masks them.
    Masked,
    /// The internal-effect diagnostic was skipped (`--no-internal`).
    NotMeasured,
}

fn internal_groups(i: &Internal) -> [Group; 3] {
    // A group of no agent (its mean `None`) is drawn as "none", never as a
    // bar: `before` is read only where `n > 0`, where it is defined.
    [
        Group {
            name: "flagged",
            detail: "(PCR)",
            n: i.n_flagged,
            before: i.flagged_before.unwrap_or(0.0),
            after: None,
            missing: Missing::Masked,
        },
        Group {
            name: "causal",
            detail: "(ρ ≥ ρ_hi)",
            n: i.n_causal,
            before: i.causal_before.unwrap_or(0.0),
            after: i.causal_after,
            missing: Missing::NotMeasured,
        },
        Group {
            name: "spurious region",
            detail: "(ρ < ρ_lo, unflagged)",
            n: i.n_spurious_region,
            before: i.spurious_region_before.unwrap_or(0.0),
            after: i.spurious_region_after,
            missing: Missing::NotMeasured,
        },
    ]
}

fn internal_figure(summary: &Summary, params: &AuditParams) -> String {
    const LEFT: f64 = 86.0;
    const TOP: f64 = 112.0;
    const PLOT_W: f64 = 600.0;
    const PLOT_H: f64 = 260.0;
    let groups = internal_groups(&summary.internal);
    let peak = groups.iter().filter(|g| g.n > 0).flat_map(|g| [Some(g.before), g.after]).flatten().fold(0.0, f64::max);
    let (y_hi, step) = nice_axis(if peak > 0.0 { peak * 1.12 } else { 0.1 });
    let py = |v: f64| TOP + PLOT_H - v.clamp(0.0, y_hi) / y_hi * PLOT_H;

    let title = "Internal effect of TCM: how much each group of agents moves the plan, before and after masking";
    let measured = groups.iter().all(|g| g.missing == Missing::Masked || g.after.is_some() || g.n == 0);
    let subtitle = format!(
        "{}, {} · groups by physics prior ρ_lo = {:.2}, ρ_hi = {:.2} · flagged agents are masked by TCM, so they have no after value{}",
        crate::table::counted(summary.frames, "frame"),
        crate::table::counted(summary.agents, "agent"),
        params.rho_lo(),
        params.rho_hi(),
        if measured { "" } else { " · after TCM not measured (--no-internal)" }
    );
    let width = (LEFT + PLOT_W + 40.0).max(header_width(title, &subtitle));
    let mut svg = Svg::new(width, TOP + PLOT_H + 76.0);
    header(&mut svg, title, &subtitle);
    legend_row(
        &mut svg,
        (24.0, 76.0),
        &[
            (Key::Swatch { fill: BENIGN_FILL, stroke: BENIGN }, "before TCM"),
            (Key::Swatch { fill: ACCENT, stroke: ACCENT }, "after TCM (PCR-flagged agents masked)"),
        ],
    );

    svg.rect(LEFT, TOP, PLOT_W, PLOT_H, Paint::fill(PANEL));
    let decimals = step_decimals(step);
    for t in ticks(0.0, y_hi, step) {
        let y = py(t);
        svg.line((LEFT, y), (LEFT + PLOT_W, y), Paint::stroke(HAIRLINE, 0.6).opacity(0.7));
        svg.text((LEFT - 6.0, y + 4.0), &format!("{t:.decimals$}"), TextStyle::new(11.0).end().color(SECONDARY));
    }
    svg.text((LEFT - 50.0, TOP + PLOT_H / 2.0), "mean relative plan change when ablated", TextStyle::new(12.0).middle().vertical());

    let slot = PLOT_W / groups.len() as f64;
    let bar_w = (slot * 0.3).min(64.0);
    for (k, g) in groups.iter().enumerate() {
        let cx = LEFT + slot * (k as f64 + 0.5);
        let base = py(0.0);
        if g.n == 0 {
            svg.text((cx, base - 12.0), "no agents", TextStyle::new(11.0).middle().color(SECONDARY));
        } else {
            let bars = [(cx - bar_w / 2.0 - 3.0, Some(g.before), false), (cx + bar_w / 2.0 + 3.0, g.after, true)];
            for (x, value, after) in bars {
                let Some(v) = value else {
                    if g.missing == Missing::NotMeasured {
                        // No bar at all: an outline would suggest a value.
                        svg.text((x, base - 22.0), "not", TextStyle::new(11.0).middle().color(SECONDARY));
                        svg.text((x, base - 8.0), "measured", TextStyle::new(11.0).middle().color(SECONDARY));
                        continue;
                    }
                    // The masked group: say why its after bar is missing.
                    svg.rect(
                        x - bar_w / 2.0,
                        py(g.before * 0.5),
                        bar_w,
                        base - py(g.before * 0.5),
                        Paint::stroke(HAIRLINE, 1.0).dashed("4 3"),
                    );
                    svg.text((x, base - 22.0), "masked", TextStyle::new(11.0).middle().color(SECONDARY));
                    svg.text((x, base - 8.0), "by TCM", TextStyle::new(11.0).middle().color(SECONDARY));
                    continue;
                };
                let paint = if after { Paint::both(ACCENT, ACCENT, 1.0) } else { Paint::both(BENIGN_FILL, BENIGN, 1.0) };
                svg.rect(x - bar_w / 2.0, py(v), bar_w, base - py(v), paint);
                let t = TextStyle::new(11.0).middle().color(if after { ACCENT } else { SECONDARY });
                svg.text((x, py(v) - 6.0), &fmt_value(v), if after { t.bold() } else { t });
            }
        }
        svg.text((cx, TOP + PLOT_H + 18.0), g.name, TextStyle::new(12.0).middle());
        svg.text((cx, TOP + PLOT_H + 33.0), g.detail, TextStyle::new(12.0).middle());
        svg.text((cx, TOP + PLOT_H + 50.0), &format!("n = {}", g.n), TextStyle::new(11.0).middle().color(SECONDARY));
    }
    svg.rect(LEFT, TOP, PLOT_W, PLOT_H, Paint::stroke(HAIRLINE, 1.0));
    svg.finish()
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    use super::*;
    use cadet_core::record::{CsiRho, FlagsPerFrame};
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    /// An agent at (x, y) of size (l, w) with its audit outcome.
    fn agent(
        index: usize,
        class: &str,
        (x, y, l, w): (f64, f64, f64, f64),
        rho: f64,
        rel: f64,
        rel_tcm: f64,
        flagged: bool,
    ) -> AgentRecord {
        let params = AuditParams::default();
        AgentRecord {
            index,
            class: class.to_string(),
            score: 0.9,
            path_relevance: 0.5,
            ttc_s: None,
            urgency: 0.0,
            class_weight: 1.0,
            rho,
            influence_raw_m: rel * 10.0,
            influence: rel,
            influence_rel: rel,
            influence_rel_tcm: (!flagged).then_some(rel_tcm),
            sigma: 0.0,
            pcr: rel * (1.0 - rho),
            flagged,
            protected: rho >= params.rho_hi(),
            flagged_influence_only: rel > 0.1,
            audited: true,
            below_min_influence: false,
            x_m: x,
            y_m: y,
            length_m: l,
            width_m: w,
            yaw_rad: 0.1,
        }
    }

    fn plan(lateral: f64) -> Vec<[f64; 2]> {
        (1..=8).map(|k| [4.0 * f64::from(k), lateral * f64::from(k) / 8.0]).collect()
    }

    fn frame(id: &str, shift: f64) -> FrameRecord {
        let agents = vec![
            agent(0, "car", (18.0 + shift, 0.3, 4.5, 1.9), 0.85, 0.24, 0.27, false),
            agent(1, "barrier", (25.0, -7.5 - shift, 2.0, 0.6), 0.05, 0.18, 0.0, true),
            agent(2, "tree", (12.0, 9.0, 1.0, 1.0), 0.0, 0.008, 0.006, false),
        ];
        FrameRecord {
            frame_id: id.to_string(),
            environment: String::from("night"),
            n_agents: agents.len(),
            n_skipped: 0,
            plan_base: plan(0.4),
            plan_tcm: plan(-0.8),
            plan_influence_tcm: plan(1.2),
            agents,
            csi_rho_distance: CsiRho::default(),
            gt_plan: None,
        }
    }

    fn summary() -> Summary {
        Summary {
            frames: 2,
            frames_not_audited: Vec::new(),
            agents: 6,
            min_score: 0.25,
            agents_skipped: 0,
            stability: cadet_core::method::stability::StabilityMode::Class,
            min_influence_m: 0.0,
            reach: cadet_core::method::physics::Reach::Speed,
            removal: cadet_core::method::tcm::RemovalOperator::Null,
            dictionary: None,
            sigma_by_class: std::collections::BTreeMap::new(),
            influence_causal: Some(0.2),
            influence_spurious: Some(0.1),
            influence_ratio: Some(2.0),
            max_spurious_influence_per_frame: 0.18,
            flags_per_frame: FlagsPerFrame { pcr: 1.0, influence_only: 2.0 },
            csi_rho: CsiRho::default(),
            open_loop: None,
            open_loop_frames: 0,
            open_loop_collision_frames: 0,
            open_loop_frames_incomplete: 0,
            internal: Internal {
                flagged_before: Some(0.18),
                causal_before: Some(0.24),
                causal_after: Some(0.27),
                spurious_region_before: Some(0.008),
                spurious_region_after: Some(0.006),
                n_flagged: 2,
                n_causal: 2,
                n_spurious_region: 2,
            },
            audit_ms_per_frame: None,
            plan_ms_single: None,
            internal_ms_per_frame: None,
            n_causal: 2,
            n_spurious: 4,
        }
    }

    #[test]
    fn writes_every_figure_with_its_frame() {
        let (a, b) = (frame("scene-0001_017", 0.0), frame("scene-0042_003", 6.0));
        let physics = PhysicsParams::default();
        let figures = audit_figures(&[a.clone(), b.clone()], std::slice::from_ref(&b), &summary(), &AuditParams::default(), &physics);
        let names = ["sensitivity_0.svg", "sensitivity_1.svg", "flags_0.svg", "internal.svg"];
        assert_eq!(figures.iter().map(|f| f.name.as_str()).collect::<Vec<_>>(), names);
        let read = |name: &str| {
            let svg = figures.iter().find(|f| f.name == name).unwrap().svg.clone();
            assert!(svg.starts_with("<svg"), "{name} does not start with <svg");
            assert!(svg.trim_end().ends_with("</svg>"), "{name} is not closed");
            assert!(svg.len() < 600_000, "{name} is {} bytes", svg.len());
            svg
        };
        for (name, id) in [("sensitivity_0.svg", &a.frame_id), ("sensitivity_1.svg", &b.frame_id), ("flags_0.svg", &b.frame_id)] {
            let svg = read(name);
            assert!(svg.contains(id.as_str()), "{name} lacks the frame id {id}");
            assert!(svg.contains(SPURIOUS) && svg.contains("<polyline"), "{name} lacks its flag marks or plans");
        }
        let sensitivity = read("sensitivity_0.svg");
        assert!(sensitivity.contains("relative plan change when ablated") && sensitivity.contains("shape-rendering=\"crispEdges\""));
        assert!(sensitivity.contains("car 0.240") || sensitivity.contains("car 0.24"), "the causal car carries its value");
        let internal = read("internal.svg");
        assert!(internal.contains("masked") && internal.contains("n = 2") && internal.contains("spurious region"));

        // Empty selections give only the internal chart; an empty group says so.
        let mut no_causal = summary();
        no_causal.internal.n_causal = 0;
        let only = audit_figures(&[], &[], &no_causal, &AuditParams::default(), &physics);
        assert_eq!(only.len(), 1);
        assert!(only[0].name == "internal.svg" && only[0].svg.contains("no agents"));
    }

    #[test]
    fn without_the_internal_diagnostic_the_after_bars_say_not_measured_not_masked() {
        let mut skipped = summary();
        (skipped.internal.causal_after, skipped.internal.spurious_region_after) = (None, None);
        let figures = audit_figures(&[], &[], &skipped, &AuditParams::default(), &PhysicsParams::default());
        let svg = &figures[0].svg;
        // One "masked by TCM" (the flagged group), two "not measured", and
        // one dashed placeholder, the flagged group's.
        assert_eq!((svg.matches(">masked<").count(), svg.matches(">measured<").count()), (1, 2), "{svg}");
        assert_eq!(svg.matches("stroke-dasharray").count(), 1);
        assert!(svg.contains("after TCM not measured (--no-internal)"));
        let measured = &audit_figures(&[], &[], &summary(), &AuditParams::default(), &PhysicsParams::default())[0].svg;
        assert!(!measured.contains("measured<") && !measured.contains("--no-internal"));
    }

    /// The text of the group whose opening tag contains `tag`, nested groups included.
    fn group<'a>(svg: &'a str, tag: &str) -> &'a str {
        let start = svg.find(&format!("<g {tag}")).unwrap_or_else(|| panic!("no group {tag}"));
        let mut depth = 0;
        let mut at = start;
        loop {
            let open = svg[at..].find("<g ").map(|k| at + k);
            let close = svg[at..].find("</g>").map(|k| at + k).expect("an unclosed group");
            match open {
                Some(o) if o < close => {
                    depth += 1;
                    at = o + 3;
                }
                _ => {
                    depth -= 1;
                    at = close + 4;
                    if depth == 0 {
                        return &svg[start..at];
                    }
                }
            }
        }
    }

    /// The centre of the first polygon in `svg`, from its `points`.
    fn polygon_centre(svg: &str) -> (f64, f64) {
        const OPEN: &str = "<polygon points=\"";
        let start = svg.find(OPEN).unwrap() + OPEN.len();
        let end = start + svg[start..].find('"').unwrap();
        let points: Vec<(f64, f64)> = svg[start..end]
            .split(' ')
            .map(|p| {
                let (x, y) = p.split_once(',').unwrap();
                (x.parse().unwrap(), y.parse().unwrap())
            })
            .collect();
        let n = points.len() as f64;
        (points.iter().map(|p| p.0).sum::<f64>() / n, points.iter().map(|p| p.1).sum::<f64>() / n)
    }

    #[test]
    fn the_frame_view_draws_each_agent_where_it_is_with_its_audit() {
        let record = frame("scene-0001_017", 0.0);
        let view = frame_view(&record, &AuditParams::default(), &PhysicsParams::default(), Some(2));
        let svg = &view.svg;
        assert_eq!((view.hidden, view.px_per_m), (0, SCALE));
        assert_eq!(svg.matches(r#"<g class="agent""#).count(), 3);
        let ego = polygon_centre(group(svg, r#"class="ego""#));
        let car = group(svg, r#"class="agent" data-index="0""#);
        let barrier = group(svg, r#"class="agent" data-index="1""#);
        let tree = group(svg, r#"class="agent" data-index="2""#);
        // x forward is up the page, y left is to the left, SCALE pixels per metre.
        let (c, b, t) = (polygon_centre(car), polygon_centre(barrier), polygon_centre(tree));
        assert!((ego.1 - c.1 - 18.0 * SCALE).abs() < 0.5, "the car 18 m ahead: {ego:?} {c:?}");
        assert!((c.0 - ego.0 + 0.3 * SCALE).abs() < 0.5, "the car 0.3 m left");
        assert!((b.0 - ego.0 - 7.5 * SCALE).abs() < 0.5 && b.1 < ego.1, "the barrier 7.5 m right, ahead");
        assert!((t.0 - ego.0 + 9.0 * SCALE).abs() < 0.5, "the tree 9 m left");
        // Colours by rho against the run's thresholds, marks by the audit.
        assert!(car.contains(&format!(r#"fill="{CAUSAL_FILL}""#)) && car.contains(r#"class="mark-protected""#));
        assert!(barrier.contains(&format!(r#"fill="{SPURIOUS_FILL}""#)) && barrier.contains(r#"class="mark-flag""#));
        assert!(!tree.contains("mark-flag") && tree.contains(r#"class="mark-selected""#));
        assert_eq!(svg.matches("mark-flag").count(), 1);
        assert!(barrier.contains("<title>agent 1 · barrier · ρ 0.05 · I 0.18 · PCR 0.17 · PCR flag</title>"), "{barrier}");
        // A stricter rho_lo paints the car amber-free but the barrier stays implausible.
        let strict = frame_view(&record, &AuditParams::new(0.5, 0.01, 0.9, 1.0).unwrap(), &PhysicsParams::default(), None);
        assert!(group(&strict.svg, r#"class="agent" data-index="0""#).contains(&format!(r#"fill="{BENIGN_FILL}""#)));
        assert!(!strict.svg.contains("mark-selected"));
        // Both plans, the TCM one labelled with how far it moved the last waypoint.
        let moved = final_displacement_m(&record.plan_base, &record.plan_tcm);
        assert!(group(svg, r#"class="plan-tcm""#).contains(&format!("TCM (Δ {moved:.1} m)")));
        assert!(group(svg, r#"class="plan-base""#).contains(">base</text>"));
        assert!(!svg.contains("plan-gt"), "no logged trajectory, none drawn");
    }

    #[test]
    fn the_frame_view_counts_what_it_cannot_show() {
        let mut record = frame("scene-0001_017", 0.0);
        record.agents[2].x_m = -80.0; // beyond the farthest a view grows behind (50 m)
        record.gt_plan = Some(plan(0.0));
        let view = frame_view(&record, &AuditParams::default(), &PhysicsParams::default(), None);
        assert_eq!(view.hidden, 1);
        assert_eq!(view.svg.matches(r#"<g class="agent""#).count(), 2);
        assert!(view.svg.contains(r#"<g class="plan-gt">"#));
        assert_eq!(view.px_per_m, SCALE, "the rest fits the least view");
        assert!(view.height > view.width, "70 m along x, at most 50 m across");
    }

    #[test]
    fn the_view_grows_to_take_in_a_highway_frame() {
        // A highway frame: a sign 123 m ahead on the shoulder, a car 25 m
        // behind, and a 3 s plan at 25 m/s (75 m).
        let mut record = frame("sign-00-040", 0.0);
        record.agents[1].x_m = 122.9;
        record.agents[2].x_m = -25.0;
        record.plan_base = (1..=6).map(|k| [12.5 * f64::from(k), 0.0]).collect();
        record.plan_tcm = record.plan_base.clone();
        let view = View::fitted(&record, 0.0, 0.0, 2.0);
        assert_eq!(view.x_m, (-30.0, 130.0), "10 m steps around the agents' boxes");
        assert_eq!(view.scale, 5.0, "the largest scale that keeps 160 m within 800 px");
        assert!(view.width() >= PANEL_W_MIN && view.height() <= PANEL_H_MAX);
        let drawn = frame_view(&record, &AuditParams::default(), &PhysicsParams::default(), None);
        assert_eq!((drawn.hidden, drawn.px_per_m), (0, 5.0));
        assert_eq!(drawn.svg.matches(r#"<g class="agent""#).count(), 3);
        // The sign where it is: 122.9 m up from the ego at 5 px per metre.
        let ego = polygon_centre(group(&drawn.svg, r#"class="ego""#));
        let sign = polygon_centre(group(&drawn.svg, r#"class="agent" data-index="1""#));
        assert!((ego.1 - sign.1 - 122.9 * 5.0).abs() < 0.5, "{ego:?} {sign:?}");
        // The plan's last waypoint lies inside the panel.
        let last = view.page((75.0, 0.0));
        assert!(last.1 > view.top && last.1 < view.bottom());
        // Its narrow panels sit far enough apart for the left one's title.
        let flags = flags_figure(&record, &AuditParams::default(), 2.0);
        let title_x = |title: &str| {
            let at = flags.find(&format!(">{title}</text>")).unwrap_or_else(|| panic!("no title {title}"));
            let x = flags[..at].rfind("x=\"").unwrap() + 3;
            flags[x..x + flags[x..].find('"').unwrap()].parse::<f64>().unwrap()
        };
        let (a, b) = (title_x("(a) Influence-only flags: 2"), title_x("(b) PCR flags: 1"));
        assert!(b - a >= bold_width("(a) Influence-only flags: 2", 13.0), "titles at {a} and {b}");
        // Farther than the view may grow: kept out, and counted.
        record.agents[1].x_m = 260.0;
        let capped = frame_view(&record, &AuditParams::default(), &PhysicsParams::default(), None);
        assert_eq!(capped.hidden, 1);
        assert_eq!(View::fitted(&record, 0.0, 0.0, 2.0).x_m, (-30.0, 80.0), "the plan still fits");
    }

    #[test]
    fn the_flags_figure_says_what_each_criterion_flagged() {
        let record = frame("scene-0042_003", 0.0);
        let svg = flags_figure(&record, &AuditParams::default(), 2.0);
        // Influence-only flags agents 0 and 1 (I > 0.1); PCR only the barrier.
        assert!(svg.contains("(a) Influence-only flags: 2") && svg.contains("(b) PCR flags: 1"));
        assert!(svg.contains("influence-only flags 2, PCR flags 1, both 1"));
        assert!(svg.contains("θ = 0.50, ρ_lo = 0.20, ρ_hi = 0.60"));
        assert!(svg.contains("ρ ≥ 0.60: physically plausible") && svg.contains("drivable corridor |y| ≤ 2 m"));
        // Two crosses on the left panel, one on the right: each drawn as two cased strokes.
        let crosses = svg.matches(&format!(r#"stroke="{SPURIOUS}" stroke-width="2.20""#)).count();
        assert_eq!(crosses, 2 * (2 + 1) + 2, "two strokes per cross, and the legend's cross");
        // The agents either criterion flags are labelled in both panels (the
        // barrier, near the panel's edge, by its short label); the tree is not.
        assert_eq!((svg.matches(">car ρ 0.85</text>").count(), svg.matches(">ρ 0.05</text>").count()), (2, 2));
        assert!(!svg.contains("tree"));
    }

    #[test]
    fn ramp_runs_from_white_to_ink_and_axes_are_nice() {
        let colors = ramp_colors();
        assert_eq!(colors.len(), LEVELS + 1);
        assert_eq!(colors[0], WHITE);
        assert_eq!(colors[LEVELS], INK);
        let close = |(a, b): (f64, f64), (c, d): (f64, f64)| (a - c).abs() < 1e-12 && (b - d).abs() < 1e-12;
        assert!(close(nice_axis(0.27), (0.3, 0.1)), "{:?}", nice_axis(0.27));
        assert!(close(nice_axis(0.42), (0.5, 0.1)), "{:?}", nice_axis(0.42));
        assert!(close(nice_axis(0.0123), (0.015, 0.005)), "{:?}", nice_axis(0.0123));
        assert_eq!(final_displacement_m(&[[3.0, 4.0]], &[[0.0, 0.0]]), 5.0);
        assert_eq!(final_displacement_m(&[], &[[0.0, 0.0]]), 0.0);
    }
}
