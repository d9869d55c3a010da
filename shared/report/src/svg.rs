//! The SVG primitives shared by the bench figures ([`crate::bench_figures`])
//! and the audit figures ([`crate::audit_figures`]): document builder, font,
//! title/subtitle header, legend, label placement and bird's-eye scene
//! pieces (corridor, ego, agent boxes with their audit marks), so both
//! figure sets look alike. The SVG is written by hand (no plotting crate);
//! the colours are [`crate::palette`]'s.

use std::fmt::{self, Write as _};

use cadet_core::geometry::box_corners;
use cadet_core::scene::EGO_BOX;

use crate::palette::{BENIGN_FILL, CAUSAL, HAIRLINE, INK, SECONDARY, SPURIOUS, WHITE};

pub(crate) const FONT: &str = "Inter, Helvetica, Arial, sans-serif";

// ---------------------------------------------------------------- SVG builder

/// Fill and stroke of one element.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Paint {
    pub(crate) fill: &'static str,
    pub(crate) stroke: &'static str,
    pub(crate) width: f64,
    pub(crate) dash: Option<&'static str>,
    pub(crate) opacity: f64,
    pub(crate) fill_opacity: f64,
}

impl Paint {
    pub(crate) const fn fill(fill: &'static str) -> Self {
        Self { fill, stroke: "none", width: 0.0, dash: None, opacity: 1.0, fill_opacity: 1.0 }
    }
    pub(crate) const fn stroke(stroke: &'static str, width: f64) -> Self {
        Self { fill: "none", stroke, width, dash: None, opacity: 1.0, fill_opacity: 1.0 }
    }
    pub(crate) const fn both(fill: &'static str, stroke: &'static str, width: f64) -> Self {
        Self { fill, stroke, width, dash: None, opacity: 1.0, fill_opacity: 1.0 }
    }
    pub(crate) const fn dashed(self, dash: &'static str) -> Self {
        Self { dash: Some(dash), ..self }
    }
    pub(crate) const fn opacity(self, opacity: f64) -> Self {
        Self { opacity, ..self }
    }
    /// Opacity of the fill only (the stroke stays opaque).
    pub(crate) const fn fill_opacity(self, fill_opacity: f64) -> Self {
        Self { fill_opacity, ..self }
    }
}

impl fmt::Display for Paint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, r#"fill="{}""#, self.fill)?;
        if self.fill_opacity < 1.0 {
            write!(f, r#" fill-opacity="{:.2}""#, self.fill_opacity)?;
        }
        if self.stroke != "none" {
            write!(f, r#" stroke="{}" stroke-width="{:.2}" stroke-linecap="round" stroke-linejoin="round""#, self.stroke, self.width)?;
        }
        if let Some(dash) = self.dash {
            write!(f, r#" stroke-dasharray="{dash}""#)?;
        }
        if self.opacity < 1.0 {
            write!(f, r#" opacity="{:.2}""#, self.opacity)?;
        }
        Ok(())
    }
}

/// Font settings of one text element.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TextStyle {
    pub(crate) size: f64,
    pub(crate) anchor: &'static str,
    pub(crate) color: &'static str,
    pub(crate) bold: bool,
    pub(crate) vertical: bool,
    pub(crate) halo: bool,
}

impl TextStyle {
    pub(crate) const fn new(size: f64) -> Self {
        Self { size, anchor: "start", color: INK, bold: false, vertical: false, halo: false }
    }
    pub(crate) const fn middle(self) -> Self {
        Self { anchor: "middle", ..self }
    }
    pub(crate) const fn end(self) -> Self {
        Self { anchor: "end", ..self }
    }
    pub(crate) const fn color(self, color: &'static str) -> Self {
        Self { color, ..self }
    }
    pub(crate) const fn bold(self) -> Self {
        Self { bold: true, ..self }
    }
    /// A white outline under the glyphs, for text over data.
    pub(crate) const fn halo(self) -> Self {
        Self { halo: true, ..self }
    }
    /// Rotated -90 degrees about its anchor point (reads bottom to top).
    pub(crate) const fn vertical(self) -> Self {
        Self { vertical: true, ..self }
    }
}

/// Estimated rendered width of `s` (sans-serif, average glyph).
pub(crate) fn text_width(s: &str, size: f64) -> f64 {
    s.chars().count() as f64 * size * 0.56
}

/// Text for an SVG's text or attribute: XML's markup escaped, and the
/// characters XML forbids (or that reorder a label) made visible.
pub(crate) fn escape(s: &str) -> String {
    crate::table::printable(s).replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

pub(crate) fn points_attr(points: &[(f64, f64)]) -> String {
    points.iter().map(|(x, y)| format!("{x:.2},{y:.2}")).collect::<Vec<_>>().join(" ")
}

/// An SVG document being written, white background first.
#[derive(Debug)]
pub(crate) struct Svg {
    width: f64,
    height: f64,
    body: String,
    clips: usize,
}

impl Svg {
    pub(crate) fn new(width: f64, height: f64) -> Self {
        let mut svg = Self { width, height, body: String::new(), clips: 0 };
        svg.rect(0.0, 0.0, width, height, Paint::fill(WHITE));
        svg
    }
    /// Appends one raw element line. Writing to a `String` cannot fail.
    pub(crate) fn push(&mut self, element: fmt::Arguments<'_>) {
        let _ = self.body.write_fmt(element);
        self.body.push('\n');
    }
    pub(crate) fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, paint: Paint) {
        self.push(format_args!(r#"<rect x="{x:.2}" y="{y:.2}" width="{:.2}" height="{:.2}" {paint}/>"#, w.max(0.0), h.max(0.0)));
    }
    pub(crate) fn line(&mut self, (x1, y1): (f64, f64), (x2, y2): (f64, f64), paint: Paint) {
        self.push(format_args!(r#"<line x1="{x1:.2}" y1="{y1:.2}" x2="{x2:.2}" y2="{y2:.2}" {paint}/>"#));
    }
    pub(crate) fn polyline(&mut self, points: &[(f64, f64)], paint: Paint) {
        self.push(format_args!(r#"<polyline points="{}" {paint}/>"#, points_attr(points)));
    }
    pub(crate) fn polygon(&mut self, points: &[(f64, f64)], paint: Paint) {
        self.push(format_args!(r#"<polygon points="{}" {paint}/>"#, points_attr(points)));
    }
    pub(crate) fn circle(&mut self, (cx, cy): (f64, f64), r: f64, paint: Paint) {
        self.push(format_args!(r#"<circle cx="{cx:.2}" cy="{cy:.2}" r="{r:.2}" {paint}/>"#));
    }
    pub(crate) fn ellipse(&mut self, (cx, cy): (f64, f64), rx: f64, ry: f64, paint: Paint) {
        self.push(format_args!(r#"<ellipse cx="{cx:.2}" cy="{cy:.2}" rx="{:.2}" ry="{:.2}" {paint}/>"#, rx.max(0.0), ry.max(0.0)));
    }
    /// A closed path through `points` (`M ... L ... Z`).
    pub(crate) fn path(&mut self, points: &[(f64, f64)], paint: Paint) {
        let d = points
            .iter()
            .enumerate()
            .map(|(i, (x, y))| format!("{}{x:.2} {y:.2}", if i == 0 { "M" } else { "L" }))
            .collect::<Vec<_>>()
            .join(" ");
        self.push(format_args!(r#"<path d="{d} Z" {paint}/>"#));
    }
    /// A path from raw path data, drawn with crisp edges (the heatmap cells).
    pub(crate) fn crisp_path(&mut self, d: &str, fill: &str) {
        self.push(format_args!(r#"<path d="{d}" fill="{fill}" shape-rendering="crispEdges"/>"#));
    }
    pub(crate) fn text(&mut self, (x, y): (f64, f64), s: &str, t: TextStyle) {
        let weight = if t.bold { r#" font-weight="600""# } else { "" };
        let rotate = if t.vertical { format!(r#" transform="rotate(-90 {x:.2} {y:.2})""#) } else { String::new() };
        let halo = if t.halo {
            format!(r#" stroke="{WHITE}" stroke-width="3" stroke-linejoin="round" paint-order="stroke""#)
        } else {
            String::new()
        };
        self.push(format_args!(
            r#"<text x="{x:.2}" y="{y:.2}" font-size="{:.0}" fill="{}" text-anchor="{}"{weight}{rotate}{halo}>{}</text>"#,
            t.size,
            t.color,
            t.anchor,
            escape(s)
        ));
    }
    /// Starts a group clipped to a page rectangle (x, y, width, height);
    /// close it with [`Svg::end_clip`].
    pub(crate) fn clip_to(&mut self, (x, y, w, h): (f64, f64, f64, f64)) {
        self.clips += 1;
        let id = self.clips;
        self.push(format_args!(
            r#"<clipPath id="clip{id}"><rect x="{x:.2}" y="{y:.2}" width="{w:.2}" height="{h:.2}"/></clipPath><g clip-path="url(#clip{id})">"#
        ));
    }
    pub(crate) fn end_clip(&mut self) {
        self.push(format_args!("</g>"));
    }
    /// Starts a group of class `class` that a page can find (and style):
    /// with `index`, a `data-index`; with `title`, a tooltip. Close it with
    /// [`Svg::end_group`].
    pub(crate) fn group(&mut self, class: &str, index: Option<usize>, title: Option<&str>) {
        let index = index.map(|k| format!(r#" data-index="{k}""#)).unwrap_or_default();
        let title = title.map(|t| format!("<title>{}</title>", escape(t))).unwrap_or_default();
        self.push(format_args!(r#"<g class="{class}"{index}>{title}"#));
    }
    pub(crate) fn end_group(&mut self) {
        self.push(format_args!("</g>"));
    }
    pub(crate) fn finish(self) -> String {
        format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" viewBox=\"0 0 {w:.0} {h:.0}\" width=\"{w:.0}\" height=\"{h:.0}\" font-family=\"{FONT}\">\n{}</svg>\n",
            self.body,
            w = self.width,
            h = self.height
        )
    }
}

/// Figure title (bold) and a secondary subtitle line under it.
pub(crate) fn header(svg: &mut Svg, title: &str, subtitle: &str) {
    svg.text((24.0, 30.0), title, TextStyle::new(14.0).bold());
    svg.text((24.0, 49.0), subtitle, TextStyle::new(12.0).color(SECONDARY));
}

/// `lo, lo + step, ..., <= hi` (with a little slack for rounding).
pub(crate) fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let n = ((hi - lo) / step + 1e-9).floor() as usize;
    (0..=n).map(|k| lo + k as f64 * step).collect()
}

// ---------------------------------------------------------------- legend

/// The glyph of one legend entry.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Key {
    Swatch { fill: &'static str, stroke: &'static str },
    Dot(&'static str),
    Line { color: &'static str, dashed: bool },
    Cross(&'static str),
    Ring(&'static str),
    MeanSd(&'static str),
    ErrorBar,
}

pub(crate) const KEY_W: f64 = 26.0;
pub(crate) const LEGEND_ROW: f64 = 19.0;

pub(crate) fn draw_key(svg: &mut Svg, key: Key, (x, y): (f64, f64)) {
    let mid = (x + KEY_W / 2.0, y);
    match key {
        Key::Swatch { fill, stroke } => svg.rect(x + 3.0, y - 6.0, KEY_W - 6.0, 12.0, Paint::both(fill, stroke, 1.0)),
        Key::Dot(c) => svg.circle(mid, 4.0, Paint::fill(c)),
        Key::Line { color, dashed } => {
            let p = Paint::stroke(color, 2.0);
            svg.line((x + 1.0, y), (x + KEY_W - 1.0, y), if dashed { p.dashed("5 3") } else { p });
        }
        Key::Cross(c) => {
            let p = Paint::stroke(c, 2.2);
            svg.line((mid.0 - 6.0, y - 6.0), (mid.0 + 6.0, y + 6.0), p);
            svg.line((mid.0 - 6.0, y + 6.0), (mid.0 + 6.0, y - 6.0), p);
        }
        Key::Ring(c) => svg.circle(mid, 6.5, Paint::stroke(c, 2.0)),
        Key::MeanSd(c) => {
            svg.ellipse(mid, 11.0, 6.5, Paint::stroke(c, 1.6));
            svg.line((mid.0 - 11.0, y), (mid.0 + 11.0, y), Paint::stroke(c, 1.6));
            svg.line((mid.0, y - 6.5), (mid.0, y + 6.5), Paint::stroke(c, 1.6));
        }
        Key::ErrorBar => {
            let p = Paint::stroke(INK, 1.2);
            svg.line((mid.0, y - 7.0), (mid.0, y + 7.0), p);
            svg.line((mid.0 - 4.0, y - 7.0), (mid.0 + 4.0, y - 7.0), p);
            svg.line((mid.0 - 4.0, y + 7.0), (mid.0 + 4.0, y + 7.0), p);
        }
    }
}

/// Legend entries: a glyph and its label, or (`None`) a section heading.
pub(crate) type LegendItems = [(Option<Key>, String)];

pub(crate) fn legend_width(items: &LegendItems) -> f64 {
    let row = |(key, label): &(Option<Key>, String)| match key {
        Some(_) => KEY_W + 6.0 + text_width(label, 12.0),
        None => text_width(label, 12.0) * 1.06, // bold
    };
    items.iter().map(row).fold(0.0, f64::max) + 20.0
}

pub(crate) fn legend_height(items: &LegendItems) -> f64 {
    items.len() as f64 * LEGEND_ROW + 12.0
}

/// A boxed vertical legend with its top-left corner at (x, y); `None` keys
/// are section headings.
pub(crate) fn legend(svg: &mut Svg, (x, y): (f64, f64), items: &LegendItems) {
    svg.rect(x, y, legend_width(items), legend_height(items), Paint::both(WHITE, HAIRLINE, 1.0));
    for (i, (key, label)) in items.iter().enumerate() {
        let row = y + 16.0 + i as f64 * LEGEND_ROW;
        match key {
            Some(k) => {
                draw_key(svg, *k, (x + 8.0, row - 4.0));
                svg.text((x + 14.0 + KEY_W, row), label, TextStyle::new(12.0));
            }
            None => svg.text((x + 8.0, row), label, TextStyle::new(12.0).bold().color(SECONDARY)),
        }
    }
}

/// A legend on one line starting at (x, y) (the row's vertical centre).
pub(crate) fn legend_row(svg: &mut Svg, (x, y): (f64, f64), items: &[(Key, &str)]) {
    let mut cursor = x;
    for &(key, label) in items {
        draw_key(svg, key, (cursor, y));
        svg.text((cursor + KEY_W + 6.0, y + 4.0), label, TextStyle::new(12.0));
        cursor += KEY_W + 6.0 + text_width(label, 12.0) + 22.0;
    }
}

// ---------------------------------------------------------------- label placement

/// An axis-aligned page rectangle (x0 < x1, y0 < y1).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rect {
    pub(crate) x0: f64,
    pub(crate) y0: f64,
    pub(crate) x1: f64,
    pub(crate) y1: f64,
}

impl Rect {
    pub(crate) fn around(points: &[(f64, f64)], pad: f64) -> Self {
        let init = Rect { x0: f64::INFINITY, y0: f64::INFINITY, x1: f64::NEG_INFINITY, y1: f64::NEG_INFINITY };
        let r = points.iter().fold(init, |r, &(x, y)| Rect { x0: r.x0.min(x), y0: r.y0.min(y), x1: r.x1.max(x), y1: r.y1.max(y) });
        Rect { x0: r.x0 - pad, y0: r.y0 - pad, x1: r.x1 + pad, y1: r.y1 + pad }
    }
    /// Area shared with `o` (0 when apart).
    pub(crate) fn overlap_area(&self, o: &Rect) -> f64 {
        (self.x1.min(o.x1) - self.x0.max(o.x0)).max(0.0) * (self.y1.min(o.y1) - self.y0.max(o.y0)).max(0.0)
    }
    pub(crate) fn inside(&self, o: &Rect) -> bool {
        self.x0 >= o.x0 && self.x1 <= o.x1 && self.y0 >= o.y0 && self.y1 <= o.y1
    }
}

/// Places small labels next to their objects without covering each other or
/// the objects already registered.
#[derive(Debug)]
pub(crate) struct Labeller {
    bounds: Rect,
    /// Objects drawn (boxes, marks, plan segments).
    taken: Vec<Rect>,
    /// Labels placed; covering one costs more than covering an object.
    texts: Vec<Rect>,
}

/// A label spot: baseline point, anchor, leader start, gap, text box.
type Spot = ((f64, f64), &'static str, (f64, f64), f64, Rect);

impl Labeller {
    /// Labels kept inside `bounds`, avoiding the objects `taken`.
    pub(crate) fn new(bounds: Rect, taken: Vec<Rect>) -> Self {
        Self { bounds, taken, texts: Vec::new() }
    }

    /// Registers an object drawn, for later labels to avoid.
    pub(crate) fn avoid(&mut self, object: Rect) {
        self.taken.push(object);
    }

    /// Registers a polyline segment by segment (each segment's box grown by
    /// `pad`), so labels may sit in the space a bent line leaves free.
    pub(crate) fn avoid_path(&mut self, points: &[(f64, f64)], pad: f64) {
        self.taken.extend(points.windows(2).map(|w| Rect::around(w, pad)));
    }

    /// Draws `label` beside `object` at the first free spot, trying right,
    /// left, above and below at growing distances (with a hairline leader
    /// when not adjacent); else the spot inside the plot that covers least.
    pub(crate) fn place(&mut self, svg: &mut Svg, object: Rect, label: &str, t: TextStyle) {
        self.place_any(svg, object, &[label], t);
    }

    /// As [`Labeller::place`] with alternatives, longest first: the first
    /// that finds a free spot is drawn, else the last at its least-covering spot.
    pub(crate) fn place_any(&mut self, svg: &mut Svg, object: Rect, labels: &[&str], t: TextStyle) {
        let mut fallback = None;
        for &label in labels {
            let (spot, free) = self.spot(object, label, t);
            fallback = Some((label, spot));
            if free {
                break;
            }
        }
        let Some((label, (at, anchor, from, gap, rect))) = fallback else { return };
        if gap > 5.0 {
            let to = (from.0.clamp(rect.x0, rect.x1), from.1.clamp(rect.y0, rect.y1));
            svg.line(from, to, Paint::stroke(SECONDARY, 0.8));
        }
        self.texts.push(rect);
        svg.text(at, label, TextStyle { anchor, ..t });
    }

    /// The best spot for `label` (baseline point, anchor, where a leader
    /// leaves the object, gap, text box) and whether it covers nothing.
    fn spot(&self, object: Rect, label: &str, t: TextStyle) -> (Spot, bool) {
        let (w, h) = (text_width(label, t.size), t.size);
        let (mid, cx) = (f64::midpoint(object.y0, object.y1), f64::midpoint(object.x0, object.x1));
        let text_box = |(x, y): (f64, f64), anchor: &str| {
            let x0 = match anchor {
                "start" => x,
                "end" => x - w,
                _ => x - w / 2.0,
            };
            // A few pixels of margin: the halo and wider fallback fonts.
            Rect { x0: x0 - 3.0, y0: y - 0.8 * h - 1.0, x1: x0 + w + 3.0, y1: y + 0.25 * h + 1.0 }
        };
        let mut spots: Vec<Spot> = Vec::new();
        let mut push = |at, anchor, from, gap| spots.push((at, anchor, from, gap, text_box(at, anchor)));
        for gap in [5.0, 16.0, 30.0, 48.0] {
            for dy in [0.0, -(h + 4.0), h + 4.0] {
                let y = mid + 0.35 * h + dy;
                push((object.x1 + gap, y), "start", (object.x1, mid), gap);
                push((object.x0 - gap, y), "end", (object.x0, mid), gap);
            }
            for (x, anchor) in [(cx, "middle"), (object.x1, "end"), (object.x0, "start")] {
                push((x, object.y0 - gap + 1.0), anchor, (cx, object.y0), gap);
                push((x, object.y1 + gap - 2.0 + 0.8 * h), anchor, (cx, object.y1), gap);
            }
        }
        // The first spot inside the plot that covers nothing, else the one covering least.
        let covered = |r: &Rect| {
            self.taken.iter().map(|o| r.overlap_area(o)).sum::<f64>() + 8.0 * self.texts.iter().map(|o| r.overlap_area(o)).sum::<f64>()
        };
        spots
            .iter()
            .filter(|s| s.4.inside(&self.bounds))
            .map(|s| (covered(&s.4), s))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map_or((spots[0], false), |(c, s)| (*s, c == 0.0))
    }
}

// ---------------------------------------------------------------- scene
//
// Bird's-eye pieces in the ego frame (x forward, y left); `page` maps an
// ego-frame point (metres) to the page. `cased` draws a white casing under
// outlines and lines so they stay legible over data (the audit heatmaps).

/// The drivable corridor `|y| <= half_width_m` between `x.0` and `x.1`
/// (metres), as the physics prior of the audit drawn saw it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Corridor {
    pub(crate) half_width_m: f64,
    pub(crate) x: (f64, f64),
}

/// The drivable corridor's fill: the page rectangle from the corner at
/// (`x.0`, left edge) to the corner at (`x.1`, right edge).
pub(crate) fn corridor_fill(svg: &mut Svg, page: impl Fn((f64, f64)) -> (f64, f64), corridor: Corridor) {
    let (x, half) = (corridor.x, corridor.half_width_m);
    // Page axes may be flipped: take the corners' extent, whichever way round.
    let (a, b) = (page((x.0, half)), page((x.1, -half)));
    svg.rect(a.0.min(b.0), a.1.min(b.1), (b.0 - a.0).abs(), (b.1 - a.1).abs(), Paint::fill(BENIGN_FILL));
}

/// The corridor's edges `|y| = half_width_m` from `x.0` to `x.1`, dashed in `color`.
pub(crate) fn corridor_edges(svg: &mut Svg, page: impl Fn((f64, f64)) -> (f64, f64), corridor: Corridor, color: &'static str, cased: bool) {
    let x = corridor.x;
    for edge in [corridor.half_width_m, -corridor.half_width_m] {
        let (a, b) = (page((x.0, edge)), page((x.1, edge)));
        if cased {
            svg.line(a, b, Paint::stroke(WHITE, 3.0).opacity(0.8));
        }
        svg.line(a, b, Paint::stroke(color, 1.2).dashed("6 4"));
    }
}

/// The ego vehicle at the origin with a heading wedge; returns its page extent.
pub(crate) fn ego(svg: &mut Svg, page: impl Fn((f64, f64)) -> (f64, f64)) -> Rect {
    let ego: Vec<(f64, f64)> = box_corners(0.0, 0.0, EGO_BOX.length_m, EGO_BOX.width_m, 0.0).into_iter().map(&page).collect();
    svg.polygon(&ego, Paint::both(WHITE, INK, 1.5));
    svg.polygon(&[page((1.9, 0.0)), page((0.9, 0.55)), page((0.9, -0.55))], Paint::fill(INK));
    Rect::around(&ego, 1.0)
}

/// An agent's oriented box from its page `corners`.
pub(crate) fn agent_box(svg: &mut Svg, corners: &[(f64, f64)], paint: Paint, cased: bool) {
    if cased {
        svg.polygon(corners, Paint::stroke(WHITE, paint.width + 2.0).opacity(0.8));
    }
    svg.polygon(corners, paint);
}

/// The audit marks of an agent whose box has page `corners`, centre `centre`
/// and half-diagonal `reach` (pixels): an amber cross when `crossed`
/// (flagged), a green ring when `ringed` (protected). Returns the page extent
/// of the box and its marks.
pub(crate) fn agent_marks(
    svg: &mut Svg,
    corners: &[(f64, f64)],
    centre: (f64, f64),
    reach: f64,
    crossed: bool,
    ringed: bool,
    cased: bool,
) -> Rect {
    let mut extent = Rect::around(corners, 1.0);
    if crossed {
        let arm = (reach * 0.75).max(6.0) + 3.0;
        for paint in [Paint::stroke(WHITE, 4.4), Paint::stroke(SPURIOUS, 2.2)] {
            svg.line((centre.0 - arm, centre.1 - arm), (centre.0 + arm, centre.1 + arm), paint);
            svg.line((centre.0 - arm, centre.1 + arm), (centre.0 + arm, centre.1 - arm), paint);
        }
        extent = Rect::around(&[(centre.0 - arm, centre.1 - arm), (centre.0 + arm, centre.1 + arm)], 1.0);
    }
    if ringed {
        let r = reach.max(5.0) + 5.0;
        if cased {
            svg.circle(centre, r, Paint::stroke(WHITE, 4.0));
        }
        svg.circle(centre, r, Paint::stroke(CAUSAL, 2.0));
        extent = Rect::around(&[(centre.0 - r, centre.1 - r), (centre.0 + r, centre.1 + r)], 1.0);
    }
    extent
}

#[cfg(test)]
mod tests {
    // In the browser (wasm-pack test), `#[test]` is wasm-bindgen-test's.
    #[cfg(target_arch = "wasm32")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    #[test]
    fn text_from_a_frame_cannot_break_the_svg_or_reorder_a_label() {
        assert_eq!(super::escape("veh\u{1b}[31m<i>\"&\u{202e}"), "veh\\u{1b}[31m&lt;i&gt;&quot;&amp;\\u{202e}");
        assert_eq!(super::escape("car"), "car");
    }
}
