//! Drawing helpers shared by the figures: output files, fonts, colour maps,
//! raster layers, arrows and contour lines.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::{Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

/// Font family name under which the embedded DejaVu Sans is registered.
pub const FONT: &str = "sans-serif";

/// A figure that can be drawn on any plotters backend.
pub trait Figure {
    /// Size in pixels (PNG) and in SVG user units.
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static;
}

/// Where a figure goes.
#[derive(Debug, Clone, clap::Args)]
pub struct OutArgs {
    /// Output path without extension: writes OUT.svg and OUT.png.
    #[arg(long, short = 'o')]
    pub out: Option<PathBuf>,
    /// Which files to write.
    #[arg(long, value_enum, default_value = "both")]
    pub format: Format,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Svg,
    Png,
    Both,
}

/// Register DejaVu Sans with plotters once per process. plotters' `ab_glyph`
/// font engine only knows fonts registered like this.
fn register_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let fonts = [
            (FontStyle::Normal, dejavu::sans::regular()),
            (FontStyle::Bold, dejavu::sans::bold()),
            (FontStyle::Italic, dejavu::sans::oblique()),
            (FontStyle::Oblique, dejavu::sans::oblique()),
        ];
        for (style, bytes) in fonts {
            // The bytes are a font file compiled into the binary: failing to
            // parse them is a build defect, not a user error.
            assert!(plotters::style::register_font(FONT, style, bytes).is_ok(), "embedded DejaVu font does not parse");
        }
    });
}

/// Write `fig` as SVG and/or PNG next to `out` (default `default_name` in the
/// current directory); returns the files written.
pub fn save<F: Figure>(fig: &F, out: &OutArgs, default_name: &str) -> Result<Vec<PathBuf>> {
    register_fonts();
    let base = out.out.clone().unwrap_or_else(|| PathBuf::from(default_name));
    if let Some(dir) = base.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let size = fig.size();
    let mut written = Vec::new();
    if matches!(out.format, Format::Svg | Format::Both) {
        let path = with_ext(&base, "svg");
        {
            let root = SVGBackend::new(&path, size).into_drawing_area();
            root.fill(&WHITE)?;
            fig.draw(&root)?;
            root.present().with_context(|| format!("cannot write {}", path.display()))?;
        }
        written.push(path);
    }
    if matches!(out.format, Format::Png | Format::Both) {
        let path = with_ext(&base, "png");
        {
            let root = BitMapBackend::new(&path, size).into_drawing_area();
            root.fill(&WHITE)?;
            fig.draw(&root)?;
            root.present().with_context(|| format!("cannot write {}", path.display()))?;
        }
        written.push(path);
    }
    for p in &written {
        println!("{}", p.display());
    }
    Ok(written)
}

/// `base` with extension `ext`, keeping any dots in the file name that are
/// not a figure extension (`fig-1.5` stays `fig-1.5.svg`).
fn with_ext(base: &Path, ext: &str) -> PathBuf {
    match base.extension().and_then(|e| e.to_str()) {
        Some("svg" | "png") => base.with_extension(ext),
        _ => {
            let mut s = base.as_os_str().to_owned();
            s.push(".");
            s.push(ext);
            PathBuf::from(s)
        }
    }
}

/// A tick label without needless decimals: `2`, `0.5`, `-1.25`, never `-0`.
pub fn tick(v: &f64) -> String {
    let v = if v.abs() < 1e-12 { 0.0 } else { *v };
    for decimals in 0..4 {
        let s = format!("{v:.decimals$}");
        if (s.parse::<f64>().unwrap_or(v) - v).abs() < 1e-9 * v.abs().max(1.0) {
            return s;
        }
    }
    format!("{v:.3}")
}

/// A colour map: linear interpolation between evenly spaced anchor colours.
#[derive(Debug, Clone, Copy)]
pub struct ColorMap(pub &'static [(u8, u8, u8)]);

impl ColorMap {
    /// Blue–white–red (ColorBrewer RdBu reversed): vorticity, positive red.
    pub const VORTICITY: ColorMap = ColorMap(&[
        (5, 48, 97),
        (33, 102, 172),
        (67, 147, 195),
        (146, 197, 222),
        (209, 229, 240),
        (247, 247, 247),
        (253, 219, 199),
        (244, 165, 130),
        (214, 96, 77),
        (178, 24, 43),
        (103, 0, 31),
    ]);
    /// Purple–white–orange (ColorBrewer PuOr reversed): vertical velocity,
    /// downflow violet and upflow orange as in the paper's policy maps.
    pub const UPFLOW: ColorMap = ColorMap(&[
        (45, 0, 75),
        (84, 39, 136),
        (128, 115, 172),
        (178, 171, 210),
        (216, 218, 235),
        (247, 247, 247),
        (254, 224, 182),
        (253, 184, 99),
        (224, 130, 20),
        (179, 88, 6),
        (127, 59, 8),
    ]);
    /// Perceptually ordered dark-to-bright (viridis anchors): seeds, agents.
    pub const SEQUENTIAL: ColorMap = ColorMap(&[
        (68, 1, 84),
        (72, 40, 120),
        (62, 74, 137),
        (49, 104, 142),
        (38, 130, 142),
        (31, 158, 137),
        (53, 183, 121),
        (109, 205, 89),
        (180, 222, 44),
        (253, 231, 37),
    ]);

    /// Colour at `s` in [0, 1] (clamped).
    pub fn at(&self, s: f64) -> RGBColor {
        let s = if s.is_finite() { s.clamp(0.0, 1.0) } else { 0.5 };
        let n = self.0.len() - 1;
        let f = s * n as f64;
        let i = (f.floor() as usize).min(n - 1);
        let w = f - i as f64;
        let (a, b) = (self.0[i], self.0[i + 1]);
        let mix = |p: u8, q: u8| (p as f64 + w * (q as f64 - p as f64)).round() as u8;
        RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
    }

    /// Colour of `v` on the symmetric scale [−limit, limit].
    pub fn diverging(&self, v: f64, limit: f64) -> RGBColor {
        self.at(0.5 + 0.5 * v / limit)
    }
}

/// Blend `c` towards white: `amount` 0 keeps it, 1 gives white.
pub fn fade(c: RGBColor, amount: f64) -> RGBColor {
    let f = |x: u8| (x as f64 + amount * (255.0 - x as f64)).round() as u8;
    RGBColor(f(c.0), f(c.1), f(c.2))
}

/// Fill a chart's plotting area with a raster layer: `color(x, y)` at the
/// centre of every pixel, in data coordinates.
pub fn raster<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    color: impl Fn(f64, f64) -> RGBColor + Sync,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let (w, h) = chart.plotting_area().dim_in_pixel();
    let xr = chart.x_range();
    let yr = chart.y_range();
    let mut buf = vec![0u8; (w * h * 3) as usize];
    for (row, line) in buf.chunks_exact_mut((w * 3) as usize).enumerate() {
        let y = yr.end - (row as f64 + 0.5) / h as f64 * (yr.end - yr.start);
        for (col, px) in line.chunks_exact_mut(3).enumerate() {
            let x = xr.start + (col as f64 + 0.5) / w as f64 * (xr.end - xr.start);
            let c = color(x, y);
            px.copy_from_slice(&[c.0, c.1, c.2]);
        }
    }
    let img =
        BitMapElement::with_owned_buffer((xr.start, yr.end), (w, h), buf).expect("buffer of the plotting area's size");
    chart.draw_series(std::iter::once(img))?;
    Ok(())
}

/// An arrow from `from` along `dir` (data units), head a fraction of its length.
pub fn arrow(from: (f64, f64), dir: (f64, f64), style: ShapeStyle) -> [PathElement<(f64, f64)>; 2] {
    let tip = (from.0 + dir.0, from.1 + dir.1);
    let (back, side) = (0.35, 0.2);
    let left = (tip.0 - back * dir.0 - side * dir.1, tip.1 - back * dir.1 + side * dir.0);
    let right = (tip.0 - back * dir.0 + side * dir.1, tip.1 - back * dir.1 - side * dir.0);
    [PathElement::new(vec![from, tip], style), PathElement::new(vec![left, tip, right], style)]
}

/// A horizontal colour bar with its scale, for a raster layer.
pub fn color_bar<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    map: ColorMap,
    limit: f64,
    label: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let mut chart = ChartBuilder::on(area)
        .margin_left(60)
        .margin_right(60)
        .margin_top(4)
        .x_label_area_size(34)
        .build_cartesian_2d(-limit..limit, 0.0..1.0)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_y_axis()
        .x_labels(5)
        .x_label_formatter(&tick)
        .x_desc(label)
        .label_style((FONT, 15))
        .axis_desc_style((FONT, 16))
        .draw()?;
    let n = 200;
    chart.draw_series((0..n).map(|k| {
        let a = -limit + 2.0 * limit * k as f64 / n as f64;
        let b = -limit + 2.0 * limit * (k + 1) as f64 / n as f64;
        Rectangle::new([(a, 0.0), (b, 1.0)], map.diverging(0.5 * (a + b), limit).filled())
    }))?;
    Ok(())
}

/// Contour lines of a scalar sampled on a regular grid (marching squares).
/// `values[j][i]` is the value at `(x0 + i dx, y0 + j dy)`; returns segments.
pub fn contour_segments(
    values: &[Vec<f64>],
    (x0, y0): (f64, f64),
    (dx, dy): (f64, f64),
    level: f64,
) -> Vec<[(f64, f64); 2]> {
    let mut segs = Vec::new();
    let ny = values.len();
    if ny < 2 {
        return segs;
    }
    let nx = values[0].len();
    // Where the level crosses the edge from corner a to corner b.
    let cross = |(xa, ya, va): (f64, f64, f64), (xb, yb, vb): (f64, f64, f64)| {
        let t = if vb != va { (level - va) / (vb - va) } else { 0.5 };
        (xa + t * (xb - xa), ya + t * (yb - ya))
    };
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            let (xl, xr, yb, yt) =
                (x0 + i as f64 * dx, x0 + (i + 1) as f64 * dx, y0 + j as f64 * dy, y0 + (j + 1) as f64 * dy);
            // Corners counter-clockwise from bottom-left.
            let c = [
                (xl, yb, values[j][i]),
                (xr, yb, values[j][i + 1]),
                (xr, yt, values[j + 1][i + 1]),
                (xl, yt, values[j + 1][i]),
            ];
            let above: Vec<bool> = c.iter().map(|p| p.2 > level).collect();
            // Edge k joins corner k and corner k+1.
            let crossed: Vec<usize> = (0..4).filter(|&k| above[k] != above[(k + 1) % 4]).collect();
            let point = |k: usize| cross(c[k], c[(k + 1) % 4]);
            match crossed.len() {
                2 => segs.push([point(crossed[0]), point(crossed[1])]),
                4 => {
                    // Saddle: the centre value decides which corners connect.
                    let centre = c.iter().map(|p| p.2).sum::<f64>() / 4.0;
                    if (centre > level) == above[0] {
                        segs.push([point(0), point(1)]);
                        segs.push([point(2), point(3)]);
                    } else {
                        segs.push([point(3), point(0)]);
                        segs.push([point(1), point(2)]);
                    }
                }
                _ => {}
            }
        }
    }
    segs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contour_of_a_circle_stays_on_the_circle() {
        // f = x² + y² on [-1, 1]²; the level 0.25 is the circle of radius 0.5.
        let n = 41;
        let h = 2.0 / (n - 1) as f64;
        let values: Vec<Vec<f64>> = (0..n)
            .map(|j| (0..n).map(|i| (-1.0 + i as f64 * h).powi(2) + (-1.0 + j as f64 * h).powi(2)).collect())
            .collect();
        let segs = contour_segments(&values, (-1.0, -1.0), (h, h), 0.25);
        assert!(segs.len() > 20, "{} segments", segs.len());
        for s in &segs {
            for p in s {
                let r = (p.0 * p.0 + p.1 * p.1).sqrt();
                assert!((r - 0.5).abs() < 0.01, "point {p:?} at radius {r}");
            }
        }
        // The segments close around the circle: total length about π.
        let length: f64 = segs.iter().map(|s| ((s[1].0 - s[0].0).powi(2) + (s[1].1 - s[0].1).powi(2)).sqrt()).sum();
        assert!((length - std::f64::consts::PI).abs() < 0.02, "length {length}");
    }

    #[test]
    fn colour_maps_hit_their_ends_and_middle() {
        let m = ColorMap::VORTICITY;
        assert_eq!(m.at(0.0), RGBColor(5, 48, 97));
        assert_eq!(m.at(1.0), RGBColor(103, 0, 31));
        assert_eq!(m.diverging(0.0, 3.0), RGBColor(247, 247, 247));
        assert_eq!(m.diverging(10.0, 3.0), m.at(1.0));
    }

    #[test]
    fn ticks_drop_needless_decimals() {
        assert_eq!(tick(&2.0), "2");
        assert_eq!(tick(&0.5), "0.5");
        assert_eq!(tick(&-0.0), "0");
        assert_eq!(tick(&-1e-17), "0");
        assert_eq!(tick(&1.25), "1.25");
    }

    #[test]
    fn output_names_get_both_extensions() {
        assert_eq!(with_ext(Path::new("docs/fig"), "svg"), PathBuf::from("docs/fig.svg"));
        assert_eq!(with_ext(Path::new("docs/fig.png"), "svg"), PathBuf::from("docs/fig.svg"));
        assert_eq!(with_ext(Path::new("tau-0.5"), "png"), PathBuf::from("tau-0.5.png"));
    }
}
