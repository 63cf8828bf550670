//! Figures: panels of line and point series, drawn as PNG and SVG with
//! `plotters` and an embedded font (DejaVu Sans, `assets/fonts/`), so that
//! plotting needs no system font, graphics library or Python.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;
use plotters::style::FontStyle;

pub use plotters::style::RGBColor;

/// The embedded font.
static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// Registers the embedded font as "sans-serif" (once per process).
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the embedded font is a valid TrueType font"));
    });
}

/// How a series is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mark {
    Line,
    Dashed,
    /// Circles at the points (experiments).
    Points,
}

/// One curve.
#[derive(Clone, Debug)]
pub struct Series {
    pub label: Option<String>,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    pub mark: Mark,
}

/// One set of axes.
#[derive(Clone, Debug, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// Axis ranges; `None`: from the data.
    pub x_range: Option<(f64, f64)>,
    pub y_range: Option<(f64, f64)>,
    pub log_x: bool,
    pub log_y: bool,
    /// Where the legend goes.
    pub legend: Legend,
    pub series: Vec<Series>,
    /// A field drawn under the series (linear axes only).
    pub map: Option<FieldMap>,
}

/// Corner of the legend.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Legend {
    #[default]
    UpperRight,
    LowerRight,
    UpperLeft,
    LowerLeft,
    /// No legend (another panel of the figure has it).
    Hidden,
}

/// Panels on a grid.
#[derive(Clone, Debug)]
pub struct Figure {
    pub panels: Vec<Panel>,
    pub columns: usize,
    /// Size of one panel in pixels.
    pub panel_size: (u32, u32),
}

/// A palette of distinguishable colours (Tol's bright scheme).
pub const PALETTE: [RGBColor; 7] = [
    RGBColor(68, 119, 170),
    RGBColor(238, 102, 119),
    RGBColor(34, 136, 51),
    RGBColor(204, 187, 68),
    RGBColor(102, 204, 238),
    RGBColor(170, 51, 119),
    RGBColor(80, 80, 80),
];

/// The k-th of n colours along a sequential scale (dark blue to yellow,
/// as viridis), for curves ordered in time or in a parameter; the palette
/// when there are few.
pub fn sequential(k: usize, n: usize) -> RGBColor {
    if n <= PALETTE.len() {
        return PALETTE[k % PALETTE.len()];
    }
    viridis(k as f64 / (n - 1) as f64)
}

/// The colour of `s` in [0, 1] (clamped) on the dark-blue-to-yellow scale
/// of [`sequential`].
pub fn viridis(s: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let s = s.clamp(0.0, 1.0) * (STOPS.len() - 1) as f64;
    let i = (s.floor() as usize).min(STOPS.len() - 2);
    let w = s - i as f64;
    let mix = |a: f64, b: f64| ((1.0 - w) * a + w * b).round() as u8;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// The colour of `s` in [-1, 1] (clamped) on a blue–white–red scale.
pub fn diverging(s: f64) -> RGBColor {
    let s = s.clamp(-1.0, 1.0);
    let (end, w) = if s < 0.0 {
        ((33.0, 102.0, 172.0), -s)
    } else {
        ((178.0, 24.0, 43.0), s)
    };
    let mix = |a: f64| ((1.0 - w) * 247.0 + w * a).round() as u8;
    RGBColor(mix(end.0), mix(end.1), mix(end.2))
}

/// An arrow: (tail, head) in axis units.
pub type Arrow = ((f64, f64), (f64, f64));

/// A cell field drawn under a panel's series: each cell of a rectilinear
/// grid filled with the colour of its value, and arrows on top.
#[derive(Clone, Debug)]
pub struct FieldMap {
    pub x_faces: Vec<f64>,
    pub y_faces: Vec<f64>,
    /// A value per cell, x fastest; NaN cells are left blank.
    pub values: Vec<f64>,
    /// The values at the two ends of the colour scale.
    pub range: (f64, f64),
    /// Blue–white–red, white at the middle of `range`; else viridis.
    pub diverging: bool,
    pub arrows: Vec<Arrow>,
}

impl FieldMap {
    fn colour(&self, v: f64) -> RGBColor {
        let (lo, hi) = self.range;
        let s = if hi > lo { (v - lo) / (hi - lo) } else { 0.5 };
        if self.diverging {
            diverging(2.0 * s - 1.0)
        } else {
            viridis(s)
        }
    }
}

/// Black, for experiments and analytic lines.
pub const INK: RGBColor = RGBColor(0, 0, 0);

impl Panel {
    /// The range of the data along one axis, padded; (0, 1) without data.
    fn data_range(&self, axis: usize, log: bool) -> (f64, f64) {
        let values = self
            .series
            .iter()
            .flat_map(|s| s.points.iter())
            .map(|p| if axis == 0 { p.0 } else { p.1 })
            .filter(|v| v.is_finite() && (!log || *v > 0.0));
        let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        if !lo.is_finite() {
            return if log { (1e-6, 1.0) } else { (0.0, 1.0) };
        }
        if log {
            return (lo / 1.5, hi * 1.5);
        }
        let pad = if hi > lo {
            0.05 * (hi - lo)
        } else {
            lo.abs().max(1.0) * 0.1
        };
        (lo - pad, hi + pad)
    }
}

/// A tick label on an axis spanning `span`: zero for values within
/// round-off of it, else as [`tick`].
fn axis_tick(v: f64, span: f64) -> String {
    if v.abs() <= 1e-9 * span {
        return "0".into();
    }
    tick(v)
}

/// A tick label: at most three significant digits, exponent form for
/// magnitudes of 1e5 and above or below 1e-3.
pub fn tick(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        let s = format!("{v:.1e}");
        return s.replace(".0e", "e");
    }
    let digits = (2 - a.log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Writes `fig` as `<stem>.png` and `<stem>.svg`; returns the two paths.
pub fn save(fig: &Figure, stem: &Path) -> Result<Vec<PathBuf>, String> {
    register_font();
    let rows = fig.panels.len().div_ceil(fig.columns.max(1)) as u32;
    let cols = fig.columns.max(1) as u32;
    let size = (fig.panel_size.0 * cols, fig.panel_size.1 * rows);
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    {
        let root = BitMapBackend::new(&png, size).into_drawing_area();
        draw(&root, fig)?;
        root.present()
            .map_err(|e| format!("{}: {e}", png.display()))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        draw(&root, fig)?;
        root.present()
            .map_err(|e| format!("{}: {e}", svg.display()))?;
    }
    Ok(vec![png, svg])
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, fig: &Figure) -> Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let rows = fig.panels.len().div_ceil(fig.columns.max(1));
    let areas = root.split_evenly((rows, fig.columns.max(1)));
    for (panel, area) in fig.panels.iter().zip(areas.iter()) {
        let x = panel
            .x_range
            .unwrap_or_else(|| panel.data_range(0, panel.log_x));
        let y = panel
            .y_range
            .unwrap_or_else(|| panel.data_range(1, panel.log_y));
        let (xr, yr) = (x.0..x.1, y.0..y.1);
        let spans = ((x.1 - x.0).abs(), (y.1 - y.0).abs());
        match (panel.log_x, panel.log_y) {
            (false, false) => draw_panel(area, panel, spans, xr, yr)?,
            (false, true) => draw_panel(area, panel, spans, xr, yr.log_scale())?,
            (true, false) => draw_panel(area, panel, spans, xr.log_scale(), yr)?,
            (true, true) => draw_panel(area, panel, spans, xr.log_scale(), yr.log_scale())?,
        }
    }
    Ok(())
}

fn draw_panel<DB, X, Y>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    spans: (f64, f64),
    x: X,
    y: Y,
) -> Result<(), String>
where
    DB: DrawingBackend,
    X: AsRangedCoord<Value = f64>,
    Y: AsRangedCoord<Value = f64>,
    X::CoordDescType: ValueFormatter<f64>,
    Y::CoordDescType: ValueFormatter<f64>,
{
    let err = |e: &dyn std::fmt::Display| e.to_string();
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(x, y)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style(("sans-serif", 12))
        .x_labels(6)
        .y_labels(6)
        .x_label_formatter(&|v| axis_tick(*v, spans.0))
        .y_label_formatter(&|v| axis_tick(*v, spans.1))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(|e| err(&e))?;
    if let Some(map) = &panel.map {
        draw_map(&mut chart, map).map_err(|e| err(&e))?;
    }
    let mut labelled = false;
    for s in &panel.series {
        let color = s.color;
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|(a, b)| {
                a.is_finite()
                    && b.is_finite()
                    && (!panel.log_y || *b > 0.0)
                    && (!panel.log_x || *a > 0.0)
            })
            .collect();
        let anno = match s.mark {
            Mark::Line => chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                .map_err(|e| err(&e))?,
            Mark::Dashed => chart
                .draw_series(DashedLineSeries::new(pts, 6, 4, color.stroke_width(2)))
                .map_err(|e| err(&e))?,
            Mark::Points => chart
                .draw_series(pts.into_iter().map(|p| Circle::new(p, 3, color.filled())))
                .map_err(|e| err(&e))?,
        };
        if let Some(label) = &s.label {
            labelled = true;
            let mark = s.mark;
            anno.label(label.as_str())
                .legend(move |(x0, y0)| match mark {
                    Mark::Points => Circle::new((x0 + 8, y0), 3, color.filled()).into_dyn(),
                    _ => PathElement::new(vec![(x0, y0), (x0 + 16, y0)], color.stroke_width(2))
                        .into_dyn(),
                });
        }
    }
    if labelled && panel.legend != Legend::Hidden {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .label_font(("sans-serif", 11))
            .position(match panel.legend {
                Legend::UpperRight => SeriesLabelPosition::UpperRight,
                Legend::LowerRight => SeriesLabelPosition::LowerRight,
                Legend::UpperLeft => SeriesLabelPosition::UpperLeft,
                Legend::LowerLeft | Legend::Hidden => SeriesLabelPosition::LowerLeft,
            })
            .draw()
            .map_err(|e| err(&e))?;
    }
    Ok(())
}

/// The cells of `map` and its arrows (heads two strokes at ±25°, in pixels).
fn draw_map<DB, X, Y>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<X, Y>>,
    map: &FieldMap,
) -> Result<(), String>
where
    DB: DrawingBackend,
    X: Ranged<ValueType = f64>,
    Y: Ranged<ValueType = f64>,
{
    let err = |e: &dyn std::fmt::Display| e.to_string();
    let nx = map.x_faces.len() - 1;
    let cells = (0..map.values.len()).filter_map(|k| {
        let (i, j) = (k % nx, k / nx);
        let v = map.values[k];
        v.is_finite().then(|| {
            Rectangle::new(
                [
                    (map.x_faces[i], map.y_faces[j]),
                    (map.x_faces[i + 1], map.y_faces[j + 1]),
                ],
                map.colour(v).filled(),
            )
        })
    });
    chart.draw_series(cells).map_err(|e| err(&e))?;
    let area = chart.plotting_area();
    let base = area.get_base_pixel();
    let pixel = |p: (f64, f64)| {
        let (x, y) = area.map_coordinate(&p);
        ((x - base.0) as f64, (y - base.1) as f64)
    };
    let pixels = area.strip_coord_spec();
    for &(tail, head) in &map.arrows {
        let (a, b) = (pixel(tail), pixel(head));
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = dx.hypot(dy);
        if len < 1.0 {
            continue;
        }
        let (ux, uy) = (dx / len, dy / len);
        let h = (0.3 * len).clamp(2.0, 6.0);
        let (c, s) = (25f64.to_radians().cos(), 25f64.to_radians().sin());
        let wing = |sign: f64| {
            let (wx, wy) = (ux * c - sign * uy * s, sign * ux * s + uy * c);
            ((b.0 - h * wx) as i32, (b.1 - h * wy) as i32)
        };
        let head = (b.0 as i32, b.1 as i32);
        pixels
            .draw(&PathElement::new(
                vec![(a.0 as i32, a.1 as i32), head],
                INK.stroke_width(1),
            ))
            .map_err(|e| err(&e))?;
        pixels
            .draw(&PathElement::new(
                vec![wing(1.0), head, wing(-1.0)],
                INK.stroke_width(1),
            ))
            .map_err(|e| err(&e))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_figure_is_written_as_png_and_svg() {
        let dir = std::env::temp_dir().join(format!("dilatant-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let series = |mark, label: &str| Series {
            label: Some(label.into()),
            points: (1..50).map(|k| (k as f64, (k as f64).sqrt())).collect(),
            color: PALETTE[0],
            mark,
        };
        let fig = Figure {
            panels: vec![
                Panel {
                    title: "(a) linear".into(),
                    x_label: "t*".into(),
                    y_label: "v*".into(),
                    series: vec![series(Mark::Line, "run"), series(Mark::Points, "exp.")],
                    ..Panel::default()
                },
                Panel {
                    title: "(b) log".into(),
                    log_y: true,
                    series: vec![series(Mark::Dashed, "run")],
                    ..Panel::default()
                },
            ],
            columns: 2,
            panel_size: (400, 300),
        };
        let files = save(&fig, &dir.join("test")).unwrap();
        let png = std::fs::read(&files[0]).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        let svg = std::fs::read_to_string(&files[1]).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("(b) log"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
