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
    let pts = |on: bool| -> Vec<(f64, f64)> {
        lines
            .iter()
            .filter_map(|l| {
                let s = if on { l.on.as_ref() } else { l.off.as_ref() }?;
                s.xtrack_rms_m
                    .is_finite()
                    .then_some((l.gnss_diffusion_m2_s.max(1e-4), s.xtrack_rms_m.max(1e-3)))
            })
            .collect()
    };
    let (on, off) = (pts(true), pts(false));
    let xs = on.iter().chain(&off).map(|p| p.0);
    let (x0, x1) = xs.fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
    let (x0, x1) = if x0 < x1 {
        (x0 / 1.5, x1 * 1.5)
    } else {
        (1e-3, 1.0)
    };
    let y1 = on.iter().chain(&off).map(|p| p.1).fold(0.5, f64::max) * 1.5;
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
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    for (level, label) in [(0.15, "0.15 m"), (0.25, "0.25 m"), (0.4, "0.4 m")] {
        chart
            .draw_series(LineSeries::new(
                [(x0, level), (x1, level)],
                RGBColor(120, 120, 120).stroke_width(1),
            ))
            .map_err(err)?
            .label(format!("target {label}"));
    }
    chart
        .draw_series(on.iter().map(|&p| Circle::new(p, 5, BLUE.filled())))
        .map_err(err)?
        .label("vision on")
        .legend(|(x, y)| Circle::new((x, y), 5, BLUE.filled()));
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
