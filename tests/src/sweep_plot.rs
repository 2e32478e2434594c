//! The sweep's PNG: on the left every flight's cross-track RMS (vision on,
//! and on the map alone) against its drawn GNSS drift `2 sigma^2 / tau`;
//! on the right the worst vision-on flight's cross-track over time.
//!
//! Drawn with plotters into an RGB buffer and encoded by `image` (the
//! crate the workspace already has), with labels in a TrueType font of
//! the system (DejaVu Sans or Liberation Sans, as Debian ships them):
//! plotters does not bundle one.

use std::path::Path;

use anyhow::{anyhow, Context};
use plotters::prelude::*;

use crate::sitl::Flight;
use crate::sweep::SweepLine;

const SIZE: (u32, u32) = (1400, 600);

const FONTS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers the first system font found as plotters' "sans-serif".
fn register_font() -> anyhow::Result<()> {
    static DONE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    DONE.get_or_init(|| {
        let path = FONTS
            .iter()
            .find(|p| Path::new(p).is_file())
            .ok_or_else(|| format!("no TrueType font for the labels (looked for {FONTS:?})"))?;
        let bytes = std::fs::read(path).map_err(|e| format!("{path}: {e}"))?;
        // Registered once for the process: plotters keeps a 'static slice.
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes.leak())
            .map_err(|_| format!("{path} is not a font plotters can read"))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("plot: {e:?}")
}

/// Writes the PNG to `path`.
pub fn draw(path: &Path, lines: &[SweepLine], worst: Option<(u32, &Flight)>) -> anyhow::Result<()> {
    register_font()?;
    let (w, h) = SIZE;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let (left, right) = root.split_horizontally(w / 2);
        scatter(&left, lines)?;
        trace(&right, worst)?;
        root.present().map_err(err)?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).context("plot buffer")?;
    img.save(path)
        .with_context(|| format!("cannot write {}", path.display()))
}

fn scatter(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    lines: &[SweepLine],
) -> anyhow::Result<()> {
    // A flight with no scored sample has no RMS to show; a vision-on flight
    // that ended in a failsafe or flew a neighbour's row is marked apart.
    let pts = |on: bool, odd: bool| -> Vec<(f64, f64)> {
        lines
            .iter()
            .filter_map(|l| {
                let s = if on { l.on.as_ref() } else { l.off.as_ref() }?;
                let is_odd = on && (s.failsafe || s.neighbour_rows > 0);
                (s.samples > 0 && s.xtrack_rms_m.is_finite() && is_odd == odd)
                    .then_some((l.gnss_diffusion_m2_s.max(1e-4), s.xtrack_rms_m.max(1e-3)))
            })
            .collect()
    };
    let (odd, off) = (pts(true, true), pts(false, false));
    let on = pts(true, false);
    let all = || on.iter().chain(&odd).chain(&off);
    let xs = all().map(|p| p.0);
    let (x0, x1) = xs.fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
    let (x0, x1) = if x0 < x1 {
        (x0 / 1.5, x1 * 1.5)
    } else {
        (1e-3, 1.0)
    };
    let y1 = all().map(|p| p.1).fold(0.5, f64::max) * 1.5;
    let mut chart = ChartBuilder::on(area)
        .caption(
            "Cross-track RMS per flight vs GNSS drift",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d((x0..x1).log_scale(), (0.01..y1).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("GNSS bias diffusion 2 sigma^2 / tau [m^2/s]")
        .y_desc("cross-track RMS [m]")
        .x_label_formatter(&|v| tidy(*v))
        .y_label_formatter(&|v| tidy(*v))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    // Issue 13's targets: median, p90 and worst.
    for (level, what, dash) in [(0.15, "median", 2), (0.25, "p90", 6), (0.4, "worst", 12)] {
        let style = RGBColor(110, 110, 110).stroke_width(2);
        chart
            .draw_series(DashedLineSeries::new(
                [(x0, level), (x1, level)],
                dash,
                4,
                style,
            ))
            .map_err(err)?
            .label(format!("target {what} {level} m"))
            .legend(move |(x, y)| {
                plotters::element::DashedPathElement::new(
                    [(x - 10, y), (x + 10, y)],
                    dash,
                    4,
                    style,
                )
            });
    }
    chart
        .draw_series(on.iter().map(|&p| Circle::new(p, 5, BLUE.filled())))
        .map_err(err)?
        .label("vision on")
        .legend(|(x, y)| Circle::new((x, y), 5, BLUE.filled()));
    chart
        .draw_series(odd.iter().map(|&p| Circle::new(p, 6, BLUE.stroke_width(2))))
        .map_err(err)?
        .label("vision on: neighbour row or failsafe")
        .legend(|(x, y)| Circle::new((x, y), 6, BLUE.stroke_width(2)));
    chart
        .draw_series(off.iter().map(|&p| TriangleMarker::new(p, 6, RED.filled())))
        .map_err(err)?
        .label("map alone")
        .legend(|(x, y)| TriangleMarker::new((x, y), 6, RED.filled()));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(err)?;
    Ok(())
}

/// A log axis's label without float noise (0.30000000000000004 -> 0.3).
fn tidy(v: f64) -> String {
    if v != 0.0 && v.abs() < 1e-3 {
        return format!("{v:.1e}");
    }
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn trace(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    worst: Option<(u32, &Flight)>,
) -> anyhow::Result<()> {
    let Some((i, f)) = worst else {
        area.titled("no vision-on flight scored", ("sans-serif", 22))
            .map_err(err)?;
        return Ok(());
    };
    let xt = &f.xtrack;
    let t0 = xt.first().map_or(0.0, |p| p.0);
    let t1 = xt.last().map_or(1.0, |p| p.0).max(t0 + 1.0);
    let y = xt.iter().map(|p| p.1.abs()).fold(0.5, f64::max) * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!(
                "Worst flight ({i}): RMS {:.3} m, cross-track after 5 s on each row",
                f.score.xtrack_rms_m
            ),
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(t0..t1, -y..y)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_label_formatter(&|v| tidy(*v))
        .y_label_formatter(&|v| tidy(*v))
        .x_desc("sim time [s]")
        .y_desc("cross-track to the planned true row [m]")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    // One series per stretch of consecutive samples (a gap is a turn).
    let mut run: Vec<(f64, f64)> = Vec::new();
    let mut runs = Vec::new();
    for &p in xt {
        if run.last().is_some_and(|q| p.0 - q.0 > 1.0) {
            runs.push(std::mem::take(&mut run));
        }
        run.push(p);
    }
    runs.push(run);
    for r in runs {
        chart
            .draw_series(LineSeries::new(r, BLUE.stroke_width(1)))
            .map_err(err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::tidy;

    #[test]
    fn a_sweep_with_no_flight_scored_still_draws_its_png() {
        let path = std::env::temp_dir().join(format!("rowpilot-sweep-{}.png", std::process::id()));
        super::draw(&path, &[], None).unwrap();
        let img = image::open(&path).unwrap();
        assert_eq!((img.width(), img.height()), super::SIZE);
        if std::env::var_os("ROWPILOT_KEEP_PNG").is_none() {
            std::fs::remove_file(&path).ok();
        }
    }

    #[test]
    fn axis_labels_carry_no_float_noise() {
        assert_eq!(tidy(0.30000000000000004), "0.3");
        assert_eq!(tidy(10.0), "10");
        assert_eq!(tidy(0.15), "0.15");
        assert_eq!(tidy(0.0001), "1.0e-4");
    }
}
