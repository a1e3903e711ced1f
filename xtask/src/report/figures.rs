//! The paper's figures from our runs, as SVG (plotters): trajectories per experiment, training
//! returns (mean and band over seeds), learned class-K functions beside the linear ones, and
//! each scenario's geometry.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use amcbf_ddpg::Method;
use amcbf_envs::{EpisodeEnd, EpisodeRecord, Scenario};
use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::study::summary::Summary;
use crate::study::Study;

/// One colour per method of [`Method::every`], in its order.
const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(214, 39, 40),
    RGBColor(127, 127, 127),
    RGBColor(23, 190, 207),
];

fn color(m: Method) -> RGBColor {
    COLORS[Method::every().position(|x| x == m).unwrap_or(0)]
}

/// Every method of the study that trains (all but the nominal controller), in report order.
fn learners(summary: &Summary) -> impl Iterator<Item = Method> + '_ {
    summary
        .methods
        .iter()
        .copied()
        .filter(|m| *m != Method::Nominal)
}

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing: {e}")
}

fn circle(c: [f64; 2], r: f64) -> Vec<(f64, f64)> {
    (0..=64)
        .map(|k| {
            let a = k as f64 / 64.0 * std::f64::consts::TAU;
            (c[0] + r * a.cos(), c[1] + r * a.sin())
        })
        .collect()
}

fn rect(x: [f64; 2], y: [f64; 2]) -> Vec<(f64, f64)> {
    vec![
        (x[0], y[0]),
        (x[1], y[0]),
        (x[1], y[1]),
        (x[0], y[1]),
        (x[0], y[0]),
    ]
}

type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// The series legend in a corner.
fn legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .position(position)
        .draw()
        .map_err(err)
}

/// The arena, obstacles and start/goal regions.
fn draw_world(chart: &mut Chart<'_, '_>, s: &Scenario) -> anyhow::Result<()> {
    for o in &s.obstacles {
        chart
            .draw_series(std::iter::once(Polygon::new(
                circle(o.center, o.radius),
                RGBColor(200, 60, 60).mix(0.35).filled(),
            )))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                circle(o.center, o.radius),
                RGBColor(160, 30, 30),
            )))
            .map_err(err)?;
    }
    chart
        .draw_series(std::iter::once(PathElement::new(
            rect(s.start.x, s.start.y),
            BLACK.mix(0.6),
        )))
        .map_err(err)?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            rect(s.goal.x, s.goal.y),
            GREEN.mix(0.8),
        )))
        .map_err(err)?;
    Ok(())
}

fn plane<'a, 'b>(area: &'a Area<'b>, s: &Scenario, caption: &str) -> anyhow::Result<Chart<'a, 'b>> {
    let (x, y) = (s.arena.x, s.arena.y);
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(x[0]..x[1], y[0]..y[1])
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("x")
        .y_desc("y")
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(err)?;
    Ok(chart)
}

/// Evaluation trajectories of every method (seed 0), with infeasible steps and collisions marked.
fn trajectories(path: &Path, e: &str, s: &Scenario, study: &Study) -> anyhow::Result<()> {
    let per: Vec<(Method, &[EpisodeRecord])> = study
        .methods
        .iter()
        .map(|&m| (m, study.episodes(e, m, 0)))
        .collect();
    trajectories_of(
        path,
        &format!("{e}: evaluation trajectories (seed 0)"),
        s,
        &per,
    )
}

/// The first five episodes of each method on the plane of `s`, with infeasible steps (magenta)
/// and collisions (red cross) marked.
pub(crate) fn trajectories_of(
    path: &Path,
    caption: &str,
    s: &Scenario,
    per_method: &[(Method, &[EpisodeRecord])],
) -> anyhow::Result<()> {
    let area = SVGBackend::new(path, (720, 720)).into_drawing_area();
    area.fill(&WHITE).map_err(err)?;
    let mut chart = plane(&area, s, caption)?;
    // Tasks drawn from a family: each episode's obstacles (the same five tasks for every
    // method, which share their evaluation episodes) instead of the scenario's.
    let drawn: Vec<&Vec<[f64; 3]>> = per_method
        .first()
        .map(|(_, eps)| {
            eps.iter()
                .take(5)
                .filter_map(|e| e.obstacles.as_ref())
                .collect()
        })
        .unwrap_or_default();
    if drawn.is_empty() {
        draw_world(&mut chart, s)?;
    } else {
        for o in drawn.iter().flat_map(|t| t.iter()) {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    circle([o[0], o[1]], o[2]),
                    RGBColor(160, 30, 30).mix(0.6),
                )))
                .map_err(err)?;
        }
    }
    for &(m, episodes) in per_method {
        let c = color(m);
        for (k, ep) in episodes.iter().enumerate().take(5) {
            let pts: Vec<(f64, f64)> = ep.path.iter().map(|p| (p[0], p[1])).collect();
            let series = chart
                .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
                .map_err(err)?;
            if k == 0 {
                series.label(m.name()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            }
            let marks: Vec<(f64, f64)> = ep
                .infeasible_steps
                .iter()
                .filter_map(|&t| pts.get(t).copied())
                .collect();
            chart
                .draw_series(
                    marks
                        .into_iter()
                        .map(|p| Circle::new(p, 4, MAGENTA.filled())),
                )
                .map_err(err)?;
            if matches!(ep.end, EpisodeEnd::Collision) {
                let p = *pts.last().expect("a path has its start");
                chart
                    .draw_series(std::iter::once(Cross::new(p, 8, RED.stroke_width(3))))
                    .map_err(err)?;
            }
        }
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    area.present().map_err(err)
}

/// One point of a curve over seeds: `(x, mean, min, max)`.
type Point = (f64, f64, f64, f64);

/// The spread over seeds of entry `k` of each seed's series, at abscissa `x`.
fn spread(x: f64, per_seed: &[Vec<f64>], k: usize) -> Point {
    let v: Vec<f64> = per_seed.iter().map(|s| s[k]).collect();
    (
        x,
        v.iter().sum::<f64>() / v.len() as f64,
        v.iter().copied().fold(f64::INFINITY, f64::min),
        v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    )
}

/// A method's mean line with its min-max band (filled at opacity `alpha`), labelled.
fn banded(chart: &mut Chart<'_, '_>, m: Method, stats: &[Point], alpha: f64) -> anyhow::Result<()> {
    let c = color(m);
    let mut band: Vec<(f64, f64)> = stats.iter().map(|s| (s.0, s.3)).collect();
    band.extend(stats.iter().rev().map(|s| (s.0, s.2)));
    chart
        .draw_series(std::iter::once(Polygon::new(band, c.mix(alpha).filled())))
        .map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            stats.iter().map(|s| (s.0, s.1)),
            c.stroke_width(2),
        ))
        .map_err(err)?
        .label(m.name())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    Ok(())
}

/// Training return per episode, mean and min-max band over seeds, per learning method.
fn returns(path: &Path, e: &str, summary: &Summary) -> anyhow::Result<()> {
    let area = SVGBackend::new(path, (800, 480)).into_drawing_area();
    area.fill(&WHITE).map_err(err)?;
    let mut curves = Vec::new();
    for m in learners(summary) {
        let per_seed = &summary.method(e, m).training_returns;
        let len = per_seed.iter().map(Vec::len).min().unwrap_or(0);
        if len == 0 {
            continue;
        }
        let stats: Vec<Point> = (0..len).map(|k| spread(k as f64, per_seed, k)).collect();
        curves.push((m, stats));
    }
    let lo = curves
        .iter()
        .flat_map(|(_, s)| s.iter().map(|v| v.2))
        .fold(f64::INFINITY, f64::min);
    let hi = curves
        .iter()
        .flat_map(|(_, s)| s.iter().map(|v| v.3))
        .fold(f64::NEG_INFINITY, f64::max);
    let n = curves
        .iter()
        .map(|(_, s)| s.len())
        .max()
        .unwrap_or(1)
        .max(2);
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo, hi)
    } else {
        (-1.0, 0.0)
    };
    let mut chart = ChartBuilder::on(&area)
        .caption(
            format!("{e}: training return per episode (mean, band = min..max over seeds)"),
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..(n - 1) as f64, lo..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("episode")
        .y_desc("return")
        .draw()
        .map_err(err)?;
    for (m, stats) in &curves {
        banded(&mut chart, *m, stats, 0.2)?;
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    area.present().map_err(err)
}

/// Evaluation success rate against training episodes (the learning curve): mean over seeds and
/// min..max band, per learning method.
fn learning(path: &Path, e: &str, summary: &Summary) -> anyhow::Result<()> {
    let area = SVGBackend::new(path, (800, 480)).into_drawing_area();
    area.fill(&WHITE).map_err(err)?;
    let mut curves = Vec::new();
    let mut last = 1.0f64;
    for m in learners(summary) {
        let per_seed = &summary.method(e, m).learning_curve;
        let episodes: Vec<f64> = per_seed
            .first()
            .map(|c| c.episode.iter().map(|&k| k as f64).collect())
            .unwrap_or_default();
        let rates: Vec<Vec<f64>> = per_seed.iter().map(|c| c.success_rate.clone()).collect();
        let len = rates
            .iter()
            .map(Vec::len)
            .min()
            .unwrap_or(0)
            .min(episodes.len());
        if len == 0 {
            continue;
        }
        last = last.max(episodes[len - 1]);
        let stats: Vec<Point> = (0..len).map(|k| spread(episodes[k], &rates, k)).collect();
        curves.push((m, stats));
    }
    let mut chart = ChartBuilder::on(&area)
        .caption(
            format!("{e}: evaluation success against training episodes (mean, band = min..max over seeds)"),
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..last, 0f64..1.05)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("training episodes")
        .y_desc("success rate")
        .draw()
        .map_err(err)?;
    for (m, stats) in &curves {
        banded(&mut chart, *m, stats, 0.15)?;
    }
    legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    area.present().map_err(err)
}

/// Learned class-K functions (every experiment, every seed, every function) beside the linear ones.
fn class_k(
    path: &Path,
    experiments: &[&str],
    scenarios: &BTreeMap<String, Scenario>,
    summary: &Summary,
) -> anyhow::Result<()> {
    let z = &summary.class_k.z;
    let area = SVGBackend::new(path, (800, 560)).into_drawing_area();
    area.fill(&WHITE).map_err(err)?;
    let mut lines: Vec<(String, RGBColor, bool, Vec<f64>)> = Vec::new();
    for (i, e) in experiments.iter().enumerate() {
        let c = COLORS[i % COLORS.len()];
        let learned = &summary.class_k.amcbf_all_functions[*e];
        for (seed, fns) in learned.iter().enumerate() {
            for (f, k) in fns.iter().enumerate() {
                let name = if fns.len() > 1 {
                    format!("{e} alpha_{} (seed {seed})", f + 1)
                } else {
                    format!("{e} kappa (seed {seed})")
                };
                lines.push((name, c, false, k.clone()));
            }
        }
        for (f, g) in scenarios[*e].class_k.linear_gains.iter().enumerate() {
            let name = format!(
                "{e} linear {g} z{}",
                if scenarios[*e].class_k.linear_gains.len() > 1 {
                    format!(" (alpha_{})", f + 1)
                } else {
                    String::new()
                }
            );
            lines.push((name, c, true, z.iter().map(|v| g * v).collect()));
        }
    }
    let lo = lines
        .iter()
        .flat_map(|l| l.3.iter().copied())
        .fold(f64::INFINITY, f64::min)
        .max(-50.0);
    let hi = lines
        .iter()
        .flat_map(|l| l.3.iter().copied())
        .fold(f64::NEG_INFINITY, f64::max)
        .min(50.0);
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo, hi)
    } else {
        (-1.0, 1.0)
    };
    let (z0, z1) = (
        z.first().copied().unwrap_or(-1.0),
        z.last().copied().unwrap_or(1.0),
    );
    let mut chart = ChartBuilder::on(&area)
        .caption(
            "learned class-K functions (solid) and the linear ones (dashed)",
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(z0..z1, lo..hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("z (h or psi_1)")
        .y_desc("kappa(z)")
        .draw()
        .map_err(err)?;
    for (name, c, dashed, k) in lines {
        let pts: Vec<(f64, f64)> = z.iter().copied().zip(k).collect();
        let style = c.stroke_width(if dashed { 1 } else { 2 });
        let series = if dashed {
            chart
                .draw_series(DashedLineSeries::new(pts, 6, 4, style))
                .map_err(err)?
        } else {
            chart
                .draw_series(LineSeries::new(pts, style))
                .map_err(err)?
        };
        if name.contains("seed 0") || dashed {
            series
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        }
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    area.present().map_err(err)
}

fn geometry(path: &Path, e: &str, s: &Scenario) -> anyhow::Result<()> {
    let area = SVGBackend::new(path, (560, 560)).into_drawing_area();
    area.fill(&WHITE).map_err(err)?;
    let mut chart = plane(
        &area,
        s,
        &format!("{e}: arena, obstacles, start (black) and goal (green) regions"),
    )?;
    draw_world(&mut chart, s)?;
    area.present().map_err(err)
}

/// Draws every figure; returns `(title, path)` per figure.
pub(crate) fn draw_all(
    dir: &Path,
    study: &Study,
    summary: &Summary,
) -> anyhow::Result<Vec<(String, PathBuf)>> {
    let experiments: Vec<&str> = study.experiments.iter().map(|e| e.as_str()).collect();
    let scenarios = &study.scenarios;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut out = Vec::new();
    for e in &experiments {
        let s = &scenarios[*e];
        let p = dir.join(format!("{e}_geometry.svg"));
        geometry(&p, e, s)?;
        out.push((format!("{e}: scenario geometry"), p));
        let p = dir.join(format!("{e}_trajectories.svg"));
        trajectories(&p, e, s, study)?;
        out.push((
            format!("{e}: evaluation trajectories (magenta: infeasible QP, red cross: collision)"),
            p,
        ));
        let p = dir.join(format!("{e}_returns.svg"));
        returns(&p, e, summary)?;
        out.push((format!("{e}: training returns over seeds"), p));
        let p = dir.join(format!("{e}_learning.svg"));
        learning(&p, e, summary)?;
        out.push((
            format!("{e}: evaluation success against training episodes"),
            p,
        ));
    }
    let p = dir.join("class_k.svg");
    class_k(&p, &experiments, scenarios, summary)?;
    out.push((
        "learned class-K functions beside the linear ones".to_string(),
        p,
    ));
    Ok(out)
}
