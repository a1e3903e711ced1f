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

use crate::study::claims::BOOTSTRAP_SEED;
use crate::study::stats::{bootstrap, iqm};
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

/// The learners of experiment `e`, copies merged: methods whose runs are the same run (such as
/// `linear-tuned` at `linear-max`'s gain, trained once and copied) have the same training
/// returns, curves and evaluation to the last bit. Each group's methods, first the one drawn.
fn distinct_learners(summary: &Summary, e: &str) -> Vec<Vec<Method>> {
    let mut groups: Vec<Vec<Method>> = Vec::new();
    for m in learners(summary) {
        let this = summary.method(e, m);
        match groups.iter_mut().find(|g| summary.method(e, g[0]) == this) {
            Some(g) => g.push(m),
            None => groups.push(vec![m]),
        }
    }
    groups
}

/// `linear-max = linear-tuned` for a group of identical methods.
fn group_label(g: &[Method]) -> String {
    g.iter().map(|m| m.name()).collect::<Vec<_>>().join(" = ")
}

/// Evaluation success against training episodes (the learning curve), one panel per distinct
/// learner: the interquartile mean over seeds with its 95 % bootstrap band, the other learners'
/// IQM in grey behind it.
fn learning(path: &Path, e: &str, summary: &Summary) -> anyhow::Result<()> {
    let (curves, last) = iqm_curves(e, summary);
    let cols = 3usize;
    let rows = curves.len().div_ceil(cols).max(1);
    let area = SVGBackend::new(path, (1080, 40 + 300 * rows as u32)).into_drawing_area();
    area.fill(&WHITE).map_err(err)?;
    let (title, body) = area.split_vertically(40);
    title
        .titled(
            &format!("{e}: evaluation success against training episodes (IQM over seeds, band = its 95 % bootstrap interval)"),
            ("sans-serif", 16),
        )
        .map_err(err)?;
    let panels = body.split_evenly((rows, cols));
    for (i, (g, stats)) in curves.iter().enumerate() {
        let mut chart = ChartBuilder::on(&panels[i])
            .caption(group_label(g), ("sans-serif", 14))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(36)
            .build_cartesian_2d(0f64..last, 0f64..1.05)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("training episodes")
            .y_desc("success")
            .x_labels(5)
            .x_label_formatter(&|x| format!("{x:.0}"))
            .draw()
            .map_err(err)?;
        for (h, others) in curves.iter() {
            if h != g {
                chart
                    .draw_series(LineSeries::new(
                        others.iter().map(|s| (s.0, s.1)),
                        RGBColor(170, 170, 170).stroke_width(1),
                    ))
                    .map_err(err)?;
            }
        }
        let c = color(g[0]);
        let mut band: Vec<(f64, f64)> = stats.iter().map(|s| (s.0, s.3)).collect();
        band.extend(stats.iter().rev().map(|s| (s.0, s.2)));
        chart
            .draw_series(std::iter::once(Polygon::new(band, c.mix(0.25).filled())))
            .map_err(err)?;
        chart
            .draw_series(LineSeries::new(
                stats.iter().map(|s| (s.0, s.1)),
                c.stroke_width(2),
            ))
            .map_err(err)?;
    }
    area.present().map_err(err)
}

/// Each distinct learner's success curve: its interquartile mean over seeds with the 95 %
/// bootstrap band, per evaluation checkpoint; and the last checkpoint's episode of all of them.
#[allow(clippy::type_complexity)]
fn iqm_curves(e: &str, summary: &Summary) -> (Vec<(Vec<Method>, Vec<Point>)>, f64) {
    let mut curves: Vec<(Vec<Method>, Vec<Point>)> = Vec::new();
    let mut last = 1.0f64;
    for g in distinct_learners(summary, e) {
        let per_seed = &summary.method(e, g[0]).learning_curve;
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
        let stats: Vec<Point> = (0..len)
            .map(|k| {
                let v: Vec<f64> = rates.iter().map(|s| s[k]).collect();
                let [lo, hi] = bootstrap(&v, BOOTSTRAP_SEED, iqm);
                (episodes[k], iqm(&v), lo, hi)
            })
            .collect();
        curves.push((g, stats));
    }
    (curves, last)
}

/// The primary claims of experiment `e` as rows: each seed's value (`A - B` minus the
/// threshold) as a dot, the effect's 95 % interval as a bar, the equivalence margin as a grey
/// band, zero as a line, and the verdict beside.
fn answers(path: &Path, e: &str, summary: &Summary) -> anyhow::Result<()> {
    let claims: Vec<&crate::study::claims::Claim> = summary.experiments[e]
        .claims
        .iter()
        .filter(|c| c.family == crate::study::declared::Family::Primary)
        .collect();
    let reach = reach(&claims);
    let rows = claims.len().max(1);
    let area = SVGBackend::new(path, (1000, 80 + 60 * rows as u32)).into_drawing_area();
    area.fill(&WHITE).map_err(err)?;
    let (plot, side) = area.split_horizontally(720);
    let mut chart = ChartBuilder::on(&plot)
        .caption(
            format!("{e}: primary claims, per seed (dots), 95 % interval (bar), margin (grey)"),
            ("sans-serif", 15),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(10)
        .build_cartesian_2d(-reach..reach, -0.5f64..rows as f64 - 0.5)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(0)
        .x_desc("A - B per seed in the claim's metric, signed so that right of 0 is the claim's direction")
        .draw()
        .map_err(err)?;
    chart
        .draw_series(std::iter::once(PathElement::new(
            vec![(0.0, -0.5), (0.0, rows as f64 - 0.5)],
            BLACK.mix(0.6),
        )))
        .map_err(err)?;
    for (i, c) in claims.iter().enumerate() {
        let y = (rows - 1 - i) as f64;
        if let Some(m) = c.margin {
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(-m, y - 0.35), (m, y + 0.35)],
                    RGBColor(200, 200, 200).mix(0.6).filled(),
                )))
                .map_err(err)?;
        }
        let n = c.per_seed.len().max(1) as f64;
        chart
            .draw_series(shifted(c).into_iter().enumerate().map(|(k, v)| {
                // Spread the seeds over the row so that equal values stay visible.
                let dy = (k as f64 + 0.5) / n * 0.5 - 0.25;
                Circle::new((v, y + dy), 3, RGBColor(31, 119, 180).filled())
            }))
            .map_err(err)?;
        if let Some([lo, hi]) = c.interval {
            let (lo, hi) = (sign(c) * (lo - c.threshold), sign(c) * (hi - c.threshold));
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(lo, y - 0.32), (hi, y - 0.32)],
                    BLACK.stroke_width(3),
                )))
                .map_err(err)?;
        }
    }
    verdicts(&side, &claims)?;
    area.present().map_err(err)
}

/// `+1`, or `-1` for a claim that `A` is less than `B`: right of zero is the claim's direction.
fn sign(c: &crate::study::claims::Claim) -> f64 {
    match c.direction {
        Some(crate::study::exact::Direction::Less) => -1.0,
        _ => 1.0,
    }
}

/// Each seed's value minus the threshold, signed by [`sign`].
fn shifted(c: &crate::study::claims::Claim) -> Vec<f64> {
    c.per_seed
        .iter()
        .map(|v| sign(c) * (v - c.threshold))
        .collect()
}

/// The half-width of the claims' axis: every seed, interval and margin inside, with room.
fn reach(claims: &[&crate::study::claims::Claim]) -> f64 {
    claims
        .iter()
        .flat_map(|c| {
            let mut v = shifted(c);
            v.extend(c.interval.into_iter().flatten().map(|x| x - c.threshold));
            v.extend(c.margin);
            v
        })
        .fold(0.0f64, |a, x| a.max(x.abs()))
        .max(1e-3)
        * 1.1
}

/// The verdict and adjusted p-value of each claim, one row each, in the side panel `side`.
fn verdicts(
    side: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
    claims: &[&crate::study::claims::Claim],
) -> anyhow::Result<()> {
    let rows = claims.len().max(1);
    let side = side.margin(38, 30, 4, 4);
    let step = (side.dim_in_pixel().1 as f64 / rows as f64).max(1.0);
    for (i, c) in claims.iter().enumerate() {
        let verdict = c.verdict.map_or("-", |v| v.label());
        let y = (step * (i as f64 + 0.5)) as i32 - 10;
        side.draw(&Text::new(
            c.id.clone(),
            (4, y),
            ("sans-serif", 13).into_font(),
        ))
        .map_err(err)?;
        side.draw(&Text::new(
            format!(
                "{verdict}, adjusted p {}",
                c.p_adjusted
                    .map_or("n/a".to_string(), crate::study::claims::fmt_p)
            ),
            (4, y + 14),
            ("sans-serif", 13).into_font(),
        ))
        .map_err(err)?;
    }
    Ok(())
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
    let lines = class_k_lines(experiments, scenarios, summary);
    let (lo, hi) = value_range(&lines);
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

/// One line of the class-K figure: its legend name, colour, whether it is dashed (a linear
/// function), and its values on the grid.
type KappaLine = (String, RGBColor, bool, Vec<f64>);

/// Every learned function (per experiment, seed and function) and every linear one.
fn class_k_lines(
    experiments: &[&str],
    scenarios: &BTreeMap<String, Scenario>,
    summary: &Summary,
) -> Vec<KappaLine> {
    let z = &summary.class_k.z;
    let mut lines: Vec<KappaLine> = Vec::new();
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
    lines
}

/// The lines' value range, clipped to [-50, 50] (or [-1, 1] when they have none).
fn value_range(lines: &[KappaLine]) -> (f64, f64) {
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
    if lo.is_finite() && hi > lo {
        (lo, hi)
    } else {
        (-1.0, 1.0)
    }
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
            format!("{e}: evaluation success against training episodes (IQM over seeds)"),
            p,
        ));
        let p = dir.join(format!("{e}_answers.svg"));
        answers(&p, e, summary)?;
        out.push((
            format!("{e}: the primary claims, seed by seed, with their verdicts"),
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
