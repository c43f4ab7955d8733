//! Learning curves: the per-episode log (`episodes.jsonl`, append-only),
//! its CSV/JSON summary and an SVG plot (plotters' SVG backend) of success
//! rate and return against environment steps.
use super::RlError;
use super::env::EpisodeEnd;
pub use crate::formats::run::{
    EpisodeLog, append_episode, append_jsonl, read_episodes, read_jsonl,
};
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One point of a learning curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    /// Env steps at the end of the episode.
    pub env_steps: u64,
    /// Episode index.
    pub episode: u32,
    /// 1 on success.
    pub success: f64,
    /// Success rate over the last `window` episodes.
    pub success_rate: f64,
    /// Environment return.
    pub env_return: f64,
}

/// Curve of the episode log with a rolling success window.
pub fn curve(eps: &[EpisodeLog], window: usize) -> Vec<CurvePoint> {
    let w = window.max(1);
    let mut out = Vec::with_capacity(eps.len());
    for (i, e) in eps.iter().enumerate() {
        let lo = (i + 1).saturating_sub(w);
        let win = &eps[lo..=i];
        let rate =
            win.iter().filter(|x| x.end == EpisodeEnd::Success).count() as f64 / win.len() as f64;
        out.push(CurvePoint {
            env_steps: e.env_steps,
            episode: e.episode,
            success: f64::from(u8::from(e.end == EpisodeEnd::Success)),
            success_rate: rate,
            env_return: e.env_return,
        });
    }
    out
}

/// Writes `curve.csv`.
pub fn write_csv(path: &Path, c: &[CurvePoint]) -> Result<(), RlError> {
    let mut s = String::from("env_steps,episode,success,success_rate,env_return\n");
    for p in c {
        s.push_str(&format!(
            "{},{},{},{:.4},{:.4}\n",
            p.env_steps, p.episode, p.success, p.success_rate, p.env_return
        ));
    }
    std::fs::write(path, s).map_err(|x| RlError::io(path, x))
}

const COLOURS: [RGBColor; 4] = [
    RGBColor(0, 90, 220),
    RGBColor(220, 0, 0),
    RGBColor(0, 150, 0),
    RGBColor(200, 0, 200),
];

/// SVG: rolling success rate (top) and return (bottom) vs env steps, one
/// line per run; `bc` draws BC-alone success rates as dashed horizontal lines.
pub fn plot(
    path: &Path,
    runs: &[(String, Vec<CurvePoint>)],
    bc: &[(String, f64)],
) -> Result<(), RlError> {
    let e = |m: String| RlError::Invalid(format!("plot {}: {m}", path.display()));
    let xmax = runs
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.env_steps))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let (rmin, rmax) = runs
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.env_return))
        .fold((0.0f64, 1.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let root = SVGBackend::new(path, (900, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let areas = root.split_evenly((2, 1));
    {
        let mut ch = ChartBuilder::on(&areas[0])
            .caption("success rate (rolling) vs env steps", ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0..xmax * 1.02, -0.02..1.02)
            .map_err(|x| e(x.to_string()))?;
        ch.configure_mesh()
            .x_desc("env steps")
            .y_desc("success rate")
            .draw()
            .map_err(|x| e(x.to_string()))?;
        for (k, (name, c)) in runs.iter().enumerate() {
            let col = COLOURS[k % COLOURS.len()];
            ch.draw_series(LineSeries::new(
                c.iter().map(|p| (p.env_steps as f64, p.success_rate)),
                col.stroke_width(2),
            ))
            .map_err(|x| e(x.to_string()))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], col.stroke_width(2)));
        }
        for (k, (name, v)) in bc.iter().enumerate() {
            let col = COLOURS[(k + runs.len()) % COLOURS.len()];
            let segs: Vec<(f64, f64)> = (0..40)
                .map(|i| (xmax * 1.02 * i as f64 / 40.0, *v))
                .collect();
            ch.draw_series(
                segs.chunks(2)
                    .map(|s| PathElement::new(s.to_vec(), col.stroke_width(1))),
            )
            .map_err(|x| e(x.to_string()))?
            .label(format!("{name} ({v:.2})"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 8, y)], col.stroke_width(1)));
        }
        ch.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK.mix(0.3))
            .draw()
            .map_err(|x| e(x.to_string()))?;
    }
    {
        let pad = 0.05 * (rmax - rmin).max(1e-3);
        let mut ch = ChartBuilder::on(&areas[1])
            .caption(
                "episode return (environment reward) vs env steps",
                ("sans-serif", 16),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0..xmax * 1.02, (rmin - pad)..(rmax + pad))
            .map_err(|x| e(x.to_string()))?;
        ch.configure_mesh()
            .x_desc("env steps")
            .y_desc("return")
            .draw()
            .map_err(|x| e(x.to_string()))?;
        for (k, (_, c)) in runs.iter().enumerate() {
            let col = COLOURS[k % COLOURS.len()];
            ch.draw_series(
                c.iter()
                    .map(|p| Circle::new((p.env_steps as f64, p.env_return), 3, col.filled())),
            )
            .map_err(|x| e(x.to_string()))?;
        }
    }
    root.present().map_err(|x| e(x.to_string()))?;
    Ok(())
}

/// The answer latencies (observation received → action sent, ms) as one
/// value per line (`answer_ms.csv`, header `answer_ms`) and an SVG
/// histogram with p50/p99/max in its caption.
pub fn write_latencies(csv: &Path, svg: &Path, ms: &[f64]) -> Result<(), RlError> {
    let mut t = String::from("answer_ms\n");
    for v in ms {
        t.push_str(&format!("{v:.4}\n"));
    }
    std::fs::write(csv, t).map_err(|x| RlError::io(csv, x))?;
    if ms.is_empty() {
        return Ok(());
    }
    let e = |m: String| RlError::Invalid(format!("plot {}: {m}", svg.display()));
    let mut s = ms.to_vec();
    s.sort_by(f64::total_cmp);
    let q = |p: f64| s[((s.len() - 1) as f64 * p).round() as usize];
    let max = s[s.len() - 1].max(1e-3);
    let bins = 60usize;
    let w = max / bins as f64;
    let mut count = vec![0u32; bins];
    for v in &s {
        count[((v / w) as usize).min(bins - 1)] += 1;
    }
    let top = f64::from(*count.iter().max().unwrap_or(&1)).max(1.0);
    let root = SVGBackend::new(svg, (900, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let mut ch = ChartBuilder::on(&root)
        .caption(
            format!(
                "answer latency, observation → action: {} answers, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
                s.len(),
                q(0.5),
                q(0.99),
                max
            ),
            ("sans-serif", 15),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..max * 1.02, (0.8f64..top * 1.5).log_scale())
        .map_err(|x| e(x.to_string()))?;
    ch.configure_mesh()
        .x_desc("ms")
        .y_desc("answers (log)")
        .draw()
        .map_err(|x| e(x.to_string()))?;
    ch.draw_series(
        count
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(i, c)| {
                let x0 = i as f64 * w;
                Rectangle::new([(x0, 0.8), (x0 + w, f64::from(*c))], COLOURS[0].filled())
            }),
    )
    .map_err(|x| e(x.to_string()))?;
    root.present().map_err(|x| e(x.to_string()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_rolls_success_and_episode_log_survives_a_torn_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("episodes.jsonl");
        let ends = [
            EpisodeEnd::StepLimit,
            EpisodeEnd::Success,
            EpisodeEnd::Success,
            EpisodeEnd::Fault,
        ];
        for (i, end) in ends.iter().enumerate() {
            append_episode(
                &p,
                &EpisodeLog {
                    episode: i as u32,
                    env_steps: 10 * (i as u64 + 1),
                    steps: 10,
                    env_return: f64::from(u8::from(*end == EpisodeEnd::Success)),
                    end: *end,
                    il_frac: 0.5,
                    updates: 0,
                    warmup: false,
                    final_goal_dist: 0.01,
                },
            )
            .unwrap();
        }
        let mut text = std::fs::read_to_string(&p).unwrap();
        text.push_str("{\"episode\":4,\"env_st");
        std::fs::write(&p, &text).unwrap();
        let eps = read_episodes(&p).unwrap();
        assert_eq!(eps.len(), 4);
        // The next session appends after cutting the torn line off, so the
        // file stays readable (not a bad line in the middle).
        let mut e5 = eps[3].clone();
        e5.episode = 5;
        append_episode(&p, &e5).unwrap();
        let eps = read_episodes(&p).unwrap();
        assert_eq!(eps.len(), 5);
        assert_eq!(eps[4], e5);
        let eps = &eps[..4];
        let c = curve(eps, 2);
        let r: Vec<f64> = c.iter().map(|x| x.success_rate).collect();
        assert_eq!(r, [0.0, 0.5, 1.0, 0.5]);
        let svg = dir.path().join("c.svg");
        plot(&svg, &[("ibrl".into(), c)], &[("bc".into(), 0.25)]).unwrap();
        assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    }
}
